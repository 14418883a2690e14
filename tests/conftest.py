"""Test-session setup.

OpenCV is imported first: when pycolmap's extension loads before cv2, later PNG writes by OpenCV or
matplotlib can abort the process (both bundle zlib); ``affineformer.sfm.database.import_pycolmap`` does
the same for library users.
"""

import importlib.util
from pathlib import Path

import cv2  # noqa: F401  (before anything that loads pycolmap, see above)
import pytest


@pytest.fixture
def load_script():
    """``load_script(name)``: the file ``scripts/<name>.py`` imported as a module (the scripts are
    not a package)."""

    def load(name: str):
        path = Path(__file__).resolve().parents[1] / "scripts" / f"{name}.py"
        spec = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        return module

    return load
