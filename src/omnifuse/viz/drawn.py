"""Whether a screenshot of the Rerun view shows drawn content: pure pixel statistics, no browser, no Rerun.

The view's blueprint (``omnifuse.viz.rerun_sink.blueprint``) puts the 3D view in the left 3/5 of the window and the
time series stacked in the right 2/5. Rerun's own interface (light panels, grey grid lines and text) is almost
colourless, while everything omnifuse draws is coloured: the paths, the vehicle, the series lines. So a region has
drawn content when enough of its pixels are saturated and they come in several distinct colours. An empty
recording, or a viewer still loading, leaves every region colourless.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# regions as fractions (x0, y0, x1, y1) of the window, inside the panels and clear of their title bars: the 3D view,
# and the right column cut into bands, so each band lies over one or two time-series panels
REGIONS: dict[str, tuple[float, float, float, float]] = {
    "3d view": (0.02, 0.10, 0.57, 0.90),
    "time series, top": (0.63, 0.07, 0.98, 0.28),
    "time series, upper middle": (0.63, 0.30, 0.98, 0.50),
    "time series, lower middle": (0.63, 0.52, 0.98, 0.72),
    "time series, bottom": (0.63, 0.74, 0.98, 0.92),
}
SATURATION_MIN = 50  # max(R, G, B) - min(R, G, B) of a drawn pixel; Rerun's greys stay below 20
MIN_COLOURED_FRACTION = 0.002  # of a region's pixels
MIN_DISTINCT_COLOURS = 3  # after quantising each channel to 8 levels


@dataclass(frozen=True, slots=True)
class RegionContent:
    """What one region of the screenshot holds: the fraction of saturated pixels and how many colours they have."""

    name: str
    coloured_fraction: float
    distinct_colours: int

    @property
    def drawn(self) -> bool:
        return self.coloured_fraction >= MIN_COLOURED_FRACTION and self.distinct_colours >= MIN_DISTINCT_COLOURS


def region_content(rgb: np.ndarray, name: str, box: tuple[float, float, float, float]) -> RegionContent:
    """Statistics of the region ``box`` (fractions of the width and height) of an (H, W, 3) uint8 image."""
    height, width = rgb.shape[:2]
    x0, y0, x1, y1 = box
    pixels = rgb[int(y0 * height):int(y1 * height), int(x0 * width):int(x1 * width), :3].reshape(-1, 3)
    if not len(pixels):
        return RegionContent(name, 0.0, 0)
    channels = pixels.astype(np.int16)
    coloured = pixels[(channels.max(axis=1) - channels.min(axis=1)) >= SATURATION_MIN]
    quantised = coloured >> 5
    distinct = len(np.unique(quantised[:, 0] * 64 + quantised[:, 1] * 8 + quantised[:, 2])) if len(coloured) else 0
    return RegionContent(name, len(coloured) / len(pixels), distinct)


def view_content(rgb: np.ndarray) -> list[RegionContent]:
    """Every region of :data:`REGIONS` in an (H, W, 3) screenshot of the view."""
    return [region_content(rgb, name, box) for name, box in REGIONS.items()]


def blank_regions(rgb: np.ndarray) -> list[str]:
    """Names of the regions without drawn content; empty when the 3D view and all time-series bands have drawn."""
    return [r.name for r in view_content(rgb) if not r.drawn]


def is_loading_screen(rgb: np.ndarray) -> bool:
    """The web viewer's dark "Loading" page (the viewer's own interface is light): the WebAssembly is not up yet."""
    return float(np.asarray(rgb[..., :3], float).mean()) < 80.0
