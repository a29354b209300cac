"""Read-only descriptions of scenes for forms and clients: the presets' values and the fields."""
from __future__ import annotations

from fastapi import APIRouter

from ...intake.scene_fields import preset_scenes, scene_fields
from ...intake.scene_request import DEFAULT_PRESET

router = APIRouter()


@router.get("/presets", summary="Every preset's full scene (SI units): the values a job starts from")
def presets() -> dict:
    return {"default": DEFAULT_PRESET, "presets": preset_scenes()}


@router.get("/scene-fields", summary="Every scene field: section, type, unit, allowed range, null allowed")
def fields() -> dict:
    return scene_fields()
