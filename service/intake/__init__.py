"""What comes in: a POST /jobs body becomes a checked scene within the service's limits, priced,
and then a job record (or the earlier result it shares). Raises problems, imports no web framework.
"""
