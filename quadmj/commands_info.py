"""``quadmj info``: print the airframe discovered from an MJCF file."""

from __future__ import annotations

import argparse
import json

import numpy as np

from quadmj.plant import Plant

__all__ = ["register", "run"]


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``info`` subcommand."""
    p = sub.add_parser("info", help="print the discovered airframe (mass, rotors, mixer, trim, controllability)")
    p.add_argument("--model", default=None, help="MJCF path or shipped airframe name (os4, x250); default os4")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Print the airframe; exit 0."""
    plant = Plant.from_path(args.model)
    desc = plant.describe()
    if args.json:
        print(json.dumps(desc, indent=2))
        return 0
    I = np.array(desc["inertia_kgm2"])
    lines = [
        f"model        {desc['source']}",
        f"mass         {desc['mass_kg']:.4g} kg   thrust/weight {desc['thrust_to_weight']:.2f}",
        f"inertia      diag {np.round(np.diag(I), 6).tolist()} kg m^2",
        f"integrator   {desc['integrator']}, dt {desc['timestep_s'] * 1e3:.3g} ms",
        f"state        {desc['state_dim']} tangent entries, {desc['input_dim']} inputs",
        f"rotor drag   {desc['rotor_drag_Nspm']:.4g} N s/m per rotor",
        "rotors       name       position [m]               spin  T range [N]      tau [s]",
    ]
    for r in desc["rotors"]:
        pos = ", ".join(f"{v:+.4f}" for v in r["position_m"])
        lines.append(
            f"             {r['name']:<10} ({pos})  {r['spin']:<4}  "
            f"{r['thrust_min_N']:.3g} .. {r['thrust_max_N']:.4g}   {r['motor_tau_s']:.3g}"
        )
    lines.append("mixer        rows [F_z, tau_x, tau_y, tau_z] per newton of each rotor")
    for row, name in zip(desc["mixer"], ("F_z", "tau_x", "tau_y", "tau_z"), strict=True):
        lines.append(f"             {name:<6} " + "  ".join(f"{v:+.5f}" for v in row))
    lines.append(f"hover trim   {np.round(desc['hover_thrust_N'], 5).tolist()} N")
    lines.append(f"controllable {desc['controllable']}: {desc['controllability']}")
    print("\n".join(lines))
    return 0
