"""The blank check on made-up pictures (no browser): Rerun's colourless interface is blank, coloured lines are not."""

from __future__ import annotations

import numpy as np

from omnifuse.viz.drawn import REGIONS, blank_regions, is_loading_screen

WIDTH, HEIGHT = 1000, 700


def test_colourless_interface_is_blank_and_coloured_lines_are_drawn() -> None:
    grey = np.full((HEIGHT, WIDTH, 3), 245, np.uint8)
    grey[::40, :, :] = 200  # grid lines
    assert blank_regions(grey) == list(REGIONS) and not is_loading_screen(grey)
    drawn = grey.copy()
    for i, color in enumerate([(40, 140, 255), (60, 200, 90), (214, 39, 40), (255, 127, 14)]):
        drawn[:, 5 + 3 * i::60, :] = color  # vertical lines across every region
    assert blank_regions(drawn) == []
    assert is_loading_screen(np.full((HEIGHT, WIDTH, 3), 15, np.uint8))
