#!/usr/bin/env python3
"""Side-by-side speed of `cdpr-sim bench` and MuJoCo on the same model, in the same run.

The MuJoCo model is the paper's kind (Section IV, Fig. 6): four bases on planar slide joints
driven by velocity actuators, their 0.30 x 0.20 x 0.15 m boxes and vertical bars, a 0.5 kg
point-mass MP on a free joint held by four spatial tendons limited to 0.70 m (ropes: they only
pull), one cylinder obstacle of the paper's size, contacts on, a 1 ms time step and 20 steps per
20 ms control period. The bases follow the same sweep as `cdpr-sim bench` (sim/src/bench.rs).

Usage: python3 bench/sim_vs_mujoco.py [--periods N] [--cdpr-sim PATH]
Prints one JSON object. Needs `pip install mujoco` (not needed by the project itself).
"""

import argparse
import json
import math
import subprocess
import sys
import time

R = 0.29  # nominal circumradius of the base square, m
OBSTACLE = (1.45, 0.45, 0.32, 0.33)  # x, y, diameter, height (as in sim/src/bench.rs)


def model_xml() -> str:
    bases = []
    tendons = []
    for i in range(4):
        a = math.pi / 4 + i * math.pi / 2
        x, y = R * math.cos(a), R * math.sin(a)
        bases.append(f"""
    <body name="base{i}" pos="{x:.6f} {y:.6f} 0">
      <joint name="bx{i}" type="slide" axis="1 0 0" damping="0"/>
      <joint name="by{i}" type="slide" axis="0 1 0" damping="0"/>
      <geom type="box" size="0.15 0.10 0.075" pos="0 0 0.075" mass="8" contype="1" conaffinity="2"/>
      <geom type="capsule" fromto="0 0 0.15 0 0 0.9" size="0.015" mass="0.5" contype="1" conaffinity="2"/>
      <site name="anchor{i}" pos="0 0 0.9"/>
    </body>""")
        tendons.append(f"""
    <spatial limited="true" range="0 0.7" width="0.003" solreflimit="0.002 1">
      <site site="anchor{i}"/><site site="mp"/>
    </spatial>""")
    z0 = 0.9 - math.sqrt(0.49 - R * R)
    ox, oy, od, oh = OBSTACLE
    actuators = "".join(
        f'<velocity joint="b{ax}{i}" kv="400" ctrlrange="-0.2 0.2"/>' for i in range(4) for ax in "xy"
    )
    return f"""
<mujoco model="cdpr-mb">
  <option timestep="0.001" integrator="implicitfast"/>
  <worldbody>
    <geom name="floor" type="plane" size="10 10 0.1" contype="0" conaffinity="0"/>
    <geom name="obstacle" type="cylinder" pos="{ox} {oy} {oh / 2}" size="{od / 2} {oh / 2}"
          contype="2" conaffinity="1"/>
    {''.join(bases)}
    <body name="mp" pos="0 0 {z0:.6f}">
      <freejoint/>
      <geom type="sphere" size="0.05" mass="0.5" contype="1" conaffinity="2"/>
      <site name="mp"/>
    </body>
  </worldbody>
  <tendon>{''.join(tendons)}</tendon>
  <actuator>{actuators}</actuator>
</mujoco>"""


def sweep(t: float, i: int):
    """Same commands as sim/src/bench.rs::sweep_command."""
    w = 2 * math.pi / 40.0
    fx, fy = 0.15 * math.cos(w * t), 0.15 * math.sin(2 * w * t)
    a = math.pi / 4 + i * math.pi / 2
    b = 0.02 * math.sin(0.5 * t + i)
    return fx + b * math.cos(a), fy + b * math.sin(a)


def mujoco_bench(periods: int) -> dict:
    import mujoco

    m = mujoco.MjModel.from_xml_string(model_xml())
    d = mujoco.MjData(m)
    period = 0.02

    def run(n, t0):
        for k in range(n):
            t = t0 + k * period
            for i in range(4):
                vx, vy = sweep(t, i)
                d.ctrl[2 * i] = vx
                d.ctrl[2 * i + 1] = vy
            mujoco.mj_step(m, d, nstep=20)

    run(1000, 0.0)
    start = time.perf_counter()
    run(periods, 1000 * period)
    wall = time.perf_counter() - start
    return {
        "control_periods_per_s": periods / wall,
        "periods": periods,
        "wall_s": wall,
        "version": mujoco.__version__,
        "mp_height_m": float(d.xpos[m.body("mp").id][2]),
    }


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--periods", type=int, default=20000)
    ap.add_argument("--cdpr-sim", default="target/release/cdpr-sim")
    args = ap.parse_args()
    ours = json.loads(
        subprocess.run(
            [args.cdpr_sim, "bench", "--periods", str(max(args.periods, 100000))],
            check=True,
            capture_output=True,
            text=True,
        ).stdout
    )
    try:
        ref = mujoco_bench(args.periods)
    except ImportError:
        print("mujoco is not installed: pip install mujoco", file=sys.stderr)
        ref = None
    out = {"cdpr_sim": ours, "mujoco": ref}
    if ref:
        out["speedup"] = ours["control_periods_per_s"] / ref["control_periods_per_s"]
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
