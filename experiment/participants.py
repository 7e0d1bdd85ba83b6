"""Participant IDs: pseudonyms that are safe as folder names, and each participant's folder
inside the sessions folder. No personal data is stored anywhere."""

from __future__ import annotations

import os
import re
from pathlib import Path

ID_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]{0,63}")
_RESERVED = {"con", "prn", "aux", "nul", *(f"com{i}" for i in range(1, 10)),
             *(f"lpt{i}" for i in range(1, 10))}


def validate_participant(participant: object) -> str:
    """The ID if it is a safe pseudonym, else ValueError saying what is wrong."""
    if not isinstance(participant, str) or participant == "":
        raise ValueError("participant ID is empty")
    shown = participant if len(participant) <= 40 else participant[:40] + "…"
    if "/" in participant or "\\" in participant or os.sep in participant:
        raise ValueError(f"participant ID {shown!r} contains a path separator")
    if ".." in participant:
        raise ValueError(f"participant ID {shown!r} contains '..'")
    if len(participant) > 64:
        raise ValueError(f"participant ID is {len(participant)} characters long (at most 64)")
    if not ID_PATTERN.fullmatch(participant):
        raise ValueError(f"participant ID {shown!r} may use only letters, digits, '_' and '-', "
                         f"starting with a letter or digit")
    if participant.lower() in _RESERVED:
        raise ValueError(f"participant ID {shown!r} is a reserved device name")
    return participant


def session_folder(root, participant: str) -> Path:
    """``root/<participant>``, checked: a valid ID whose resolved folder lies inside root."""
    validate_participant(participant)
    base = Path(root).resolve()
    folder = (base / participant).resolve()
    if folder.parent != base:
        raise ValueError(f"participant folder for {participant!r} resolves to {folder}, "
                         f"outside {base}")
    return folder
