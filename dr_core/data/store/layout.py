"""Where things live in a library folder (shared by every part of the store)::

<library>/library.db        SQLite (WAL mode): metadata, demos, keyframes, labels,
                            label history, flags
<library>/images/<demo>/     image files, one per keyframe and camera
"""

from __future__ import annotations

DB_NAME = "library.db"
IMAGES_DIR = "images"
DISPLAY_SUFFIX = "_display"  # image key of a camera's display render (>= 256 px): front -> front_display
