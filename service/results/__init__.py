"""What a finished job leaves: its end recorded (recording), its files (files), checked before they
are served or shared (integrity), and its figures (render, figures). No web imports.
"""
