"""Label the shared tabletop frame through the real labelling page (headless Chromium), as a
user clicks: two fingers, then the jaw size, for each grasp below (chosen by eye on the image,
one or two per object; the Cheez-It box is wider than the 14 cm gripper and has none).

    egagrasp capture --camera replay:../shared/data/scenes/tabletop_rgbd --out WORK/frames
    python scripts/label_tabletop.py WORK/frames

Grasps: centre x, y (px), angle (degrees, counter-clockwise on screen), opening, jaw (px).
"""

from __future__ import annotations

import math
import sys

import numpy as np

#: (object, x, y, angle°, opening, jaw) — by eye on color.png (1 px ≈ 1 mm at the table)
GRASPS = [
    ("cylinder (chips can)", 410, 300, 58, 100, 30),
    ("banana", 522, 262, 24, 70, 24),
    ("cup", 650, 325, 0, 120, 30),
    ("bottle", 688, 440, 0, 115, 30),
    ("soup can", 550, 448, 47, 110, 30),
    ("drill (body)", 440, 560, 0, 80, 30),
    ("toy elephant", 640, 125, 18, 80, 24),
    ("blue toy block", 372, 368, 0, 50, 20),
    ("drill (battery end)", 625, 555, 0, 70, 24),
]


def main(folder: str) -> int:
    from egagrasp.bench.label import LabelerPage, open_browser
    from egagrasp.label.app import ServerThread, create_app

    app = create_app(folder, predictor=None, user="session-4")
    with ServerThread(app) as server:
        driver = open_browser()
        try:
            page = LabelerPage(driver, server.url).open(0)
            for name, x, y, a, opening, jaw in GRASPS:
                d = np.array([math.cos(math.radians(a)), -math.sin(math.radians(a))])
                n = np.array([d[1], -d[0]])  # across the opening axis
                p1, p2 = np.array([x, y]) - d * opening / 2, np.array([x, y]) + d * opening / 2
                page.click_image(*p1)
                page.click_image(*p2)
                page.click_image(*(np.array([x, y]) + n * jaw / 2))
                page.wait_idle()
                print(f"{name}: drawn")
            st = page.state()
            print(f"{len(st['grasps'])} grasps saved, errors {st['errors']}")
        finally:
            driver.quit()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
