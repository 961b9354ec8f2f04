"""Render the home scene (robot at home, the person at the start pose) to a PNG.

    python scripts/render_scene.py --out scene.png [--camera overview] [--width 1280 --height 720]

Same as ``handover-sim render-scene``.
"""

from __future__ import annotations

import argparse


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="scene.png")
    p.add_argument("--camera", default="overview")
    p.add_argument("--width", type=int, default=1280)
    p.add_argument("--height", type=int, default=720)
    a = p.parse_args(argv)
    from handover_sim.sim.render import render_scene_image

    print(f"wrote {render_scene_image(a.out, camera=a.camera, width=a.width, height=a.height)}")


if __name__ == "__main__":
    main()
