"""Test-session setup.

OpenCV is imported first: when pycolmap's extension loads before cv2, later PNG writes by OpenCV or
matplotlib can abort the process (both bundle zlib); ``affineformer.sfm.database.import_pycolmap`` does
the same for library users.
"""

import cv2  # noqa: F401
