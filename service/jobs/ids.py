"""Job ids: random, and safe in paths and URLs."""
from __future__ import annotations

import secrets


def new_job_id() -> str:
    """16 hex digits: unguessable enough for a lab, and safe in paths (checked by is_job_id)."""
    return secrets.token_hex(8)


def is_job_id(text: str) -> bool:
    return len(text) == 16 and all(c in "0123456789abcdef" for c in text)
