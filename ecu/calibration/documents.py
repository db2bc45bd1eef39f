"""The file references of an ecu.toml document, made absolute or re-pointed.

``vehicle_file`` and ``roads_file`` are relative to the file: made absolute to compare
documents from two directories, or re-pointed to save a document elsewhere (``antishuffle
calib save``).
"""

from __future__ import annotations

import copy
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any


_FILE_REFERENCES = ("vehicle_file", "roads_file")   # [controller] keys, relative to the file


def relocate_document(document: Mapping[str, Any], source: Path, target: Path) -> dict[str, Any]:
    """A copy of ``document`` (read from ``source``) whose file references (vehicle_file,
    roads_file) point to the same files when the copy is saved as ``target``."""
    doc = with_absolute_files(document, source)
    controller = doc.get("controller", {})
    for name in _FILE_REFERENCES:
        if name in controller:
            controller[name] = os.path.relpath(controller[name], Path(target).resolve().parent)
    return doc


def with_absolute_files(document: Mapping[str, Any], source: Path) -> dict[str, Any]:
    """A copy of ``document`` (read from ``source``) with absolute file references, so that two
    documents from different directories compare equal when they name the same files."""
    doc = copy.deepcopy(dict(document))
    controller = doc.get("controller", {})
    for name in _FILE_REFERENCES:
        if name in controller:
            controller[name] = str((Path(source).resolve().parent / controller[name]).resolve())
    return doc
