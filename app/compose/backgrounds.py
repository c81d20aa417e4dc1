"""The matting backgrounds by name (eq 19–21 need two that differ), and the shot's defaults.

A module of constants only, so that the configuration can offer these names cheaply."""

# Matting backgrounds as the display shows them, in linear light: the paper's dark blue and dark
# green (sRGB 0/0/128 and 0/128/0), and black and white. The configuration offers these names.
BACKGROUNDS: dict[str, tuple[float, float, float]] = {
    "dark-blue": (0.0, 0.0, 0.2158605),
    "dark-green": (0.0, 0.2158605, 0.0),
    "black": (0.0, 0.0, 0.0),
    "white": (1.0, 1.0, 1.0),
}
DEFAULT_BACKGROUNDS = ("dark-blue", "dark-green")
# Clean background plates at each focus: twice the photos, measured better mattes (issue 4).
CLEAN_PLATES_BY_DEFAULT = True
