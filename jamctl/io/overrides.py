"""``--set KEY=VALUE`` overrides of the command line, read as TOML values (apart from the scene
loader, so a command that reads no scene does not import it)."""

from __future__ import annotations

import tomllib
from typing import Any

from jamctl.errors import SceneError


def parse_override(text: str) -> tuple[str, Any]:
    """``KEY=VALUE`` from the CLI; VALUE is read as a TOML value (bare words as strings;
    ``true``/``false`` in any case as booleans)."""
    if "=" not in text:
        raise SceneError(f"--set {text}: expected KEY=VALUE")
    key, raw = text.split("=", 1)
    key = key.strip()
    if raw.strip().lower() in ("true", "false"):
        return key, raw.strip().lower() == "true"
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return key, value
