"""The strongest steady wind the boat can hold the trailer's axis against at the loading zone's 650 RPM.

    python benchmarks/wind_limit.py                 # directions 0-180 deg every 15 deg (~5 s)
    python benchmarks/wind_limit.py --step 5 --crab 4 10 30

For each wind direction (trailer frame, the direction it blows from: 0 blows down the ramp at the boat,
90 from its port side, 180 from astern) and each crab-angle bound it prints the strongest steady wind for
which a steady run up the axis exists (:func:`mpc_agent.wind_limit.holdable_wind`), with the crab angle
and the azimuth that hold it. 4 deg is about what the rails take: a hull crabbed more wedges between the
guide-ons (``MPCConfig.rails_q_y``'s note); 5 deg is the heading tolerance that loads.
"""

from __future__ import annotations

import argparse
import math

from mpc_agent.wind_limit import MAX_SEARCHED_WIND, holdable_wind


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--step", type=float, default=15.0, help="direction step [deg]")
    parser.add_argument("--crab", type=float, nargs="+", default=[4.0, 10.0, 30.0], help="crab bounds [deg]")
    parser.add_argument("--rpm", type=float, default=None, help="RPM in gear (default: the zone's 650)")
    args = parser.parse_args()
    print("| wind from [deg] | " + " | ".join(f"crab <= {c:g} deg: wind [m/s] (crab, azimuth [deg])"
                                             for c in args.crab) + " |")
    print("|---|" + "---|" * len(args.crab))
    deg = 0.0
    while deg <= 180.0 + 1e-9:
        cells = []
        for crab in args.crab:
            run = holdable_wind(math.radians(deg), max_crab=math.radians(crab), rpm=args.rpm)
            speed = f">= {MAX_SEARCHED_WIND:g}" if run.wind_speed >= MAX_SEARCHED_WIND - 1e-6 else f"{run.wind_speed:.1f}"
            cells.append(f"{speed} ({math.degrees(run.psi):.1f}, {math.degrees(run.alpha):.1f})")
        print(f"| {deg:g} | " + " | ".join(cells) + " |")
        deg += args.step


if __name__ == "__main__":
    main()
