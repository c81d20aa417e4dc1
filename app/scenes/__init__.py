"""The curator's scenes: inspection of a glTF file (validation, depth range, suggested focus,
thumbnail) and the station's scene list on the data partition (import, rename, hide, remove)."""
