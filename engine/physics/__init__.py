"""Material laws (one module per law family) and the nose geometry for contact."""
