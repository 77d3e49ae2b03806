"""Fly the paper's 20 s scenario in MuJoCo with AFTNC and write the README's figure
(docs/img/flight.png). A thin wrapper: `python scripts/readme_figure.py [--out PATH]`."""

import argparse

from tiltquad.allocation import Allocator
from tiltquad.control import make_controller
from tiltquad.plants import MujocoPlant
from tiltquad.plots import flight_figure
from tiltquad.sim import simulate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", default="docs/img/flight.png")
    parser.add_argument("--duration", type=float, default=20.0)
    args = parser.parse_args()
    plant = MujocoPlant()
    log = simulate(plant, make_controller("aftnc", plant.params), args.duration,
                   allocator=Allocator(plant.model), plant_name="mujoco")
    print(log.status, f"{log.wall_s:.1f} s wall", flight_figure(log, args.out))


if __name__ == "__main__":
    main()
