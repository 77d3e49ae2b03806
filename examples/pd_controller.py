"""A PD controller of your own flying the MuJoCo tiltquad through the allocator.

    .venv/bin/python examples/pd_controller.py [--rrd out/pd.rrd] [--duration 10]

The vehicle is fully actuated, so position and attitude are two decoupled PD loops: a world
force from the position error (plus the weight) and a body torque from the attitude error. The
flight loop, the allocator, the log, the metrics and the .rrd are the package's, exactly as for
the built-in controllers; this file is only the controller (docs/flight-loop.md, "Your own
controller").
"""

import argparse

import numpy as np

from tiltquad.frames import r1, rot_e2b
from tiltquad.state import Wrench


class PD:
    """u = m R_E2B (kp e_xi + kd e_xi_dot + xi_d_ddot - g), tau_b = R1 (kp e_eta + kd e_eta_dot)
    scaled by the inertia; the gains give about 1 s of settling."""

    def __init__(self, params, dt=1e-3, kp=(6.0, 40.0), kd=(5.0, 10.0)):
        self.dt, self.params = dt, params
        self.kp, self.kd = kp, kd

    def reset(self):
        pass

    def update(self, state, ref):
        m, inertia, g = self.params.mass, self.params.inertia, self.params.gravity
        pos, att = ref.position, ref.attitude
        acc = (self.kp[0] * (pos.pos - state.xi) + self.kd[0] * (pos.vel - state.xi_dot)
               + pos.acc)
        force = rot_e2b(state.eta) @ (m * (acc - g))
        alpha = (self.kp[1] * (att.pos - state.eta) + self.kd[1] * (att.vel - state.eta_dot)
                 + att.acc)
        torque = inertia * (r1(state.eta) @ alpha)
        return Wrench(force, torque)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=10.0)
    parser.add_argument("--rrd", default="out/pd.rrd")
    args = parser.parse_args()

    from tiltquad.allocation import Allocator
    from tiltquad.metrics import flight_metrics
    from tiltquad.plants import MujocoPlant
    from tiltquad.references import Figure8
    from tiltquad.rerun_log import write_rrd
    from tiltquad.sim import simulate

    plant = MujocoPlant()
    log = simulate(plant, PD(plant.params), args.duration, reference=Figure8(),
                   allocator=Allocator(plant.model))
    write_rrd(log, args.rrd, plant.geometry)
    metrics = flight_metrics(log)
    print(f"{log.status}: {args.duration:g} s in {log.wall_s:.2f} s, written to {args.rrd}")
    for key, unit in (("rms_xi_2_5", "m"), ("rms_eta_2_5", "rad"), ("rms_xi_5_20", "m"),
                      ("rms_eta_5_20", "rad")):
        value = metrics[key]  # None when the flight does not cover the window
        shown = "-" if value is None else np.round(value, 5).tolist()
        print(f"{key + ' (' + unit + '):':20s} {shown}")


if __name__ == "__main__":
    main()
