"""``quadmj info``: print the airframe discovered from an MJCF file."""

from __future__ import annotations

import argparse
import json

import numpy as np

from quadmj import api

__all__ = ["register", "run"]


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``info`` subcommand."""
    p = sub.add_parser("info", help="print the discovered airframe (mass, rotors, mixer, trim, controllability)")
    p.add_argument("--model", default=None, help="MJCF path or shipped airframe name (os4, x250, cf2); default os4")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.set_defaults(func=run)


def _num(v, fmt: str) -> str:
    return "n/a" if v is None else format(v, fmt)


def run(args: argparse.Namespace) -> int:
    """Print the airframe; exit 0."""
    desc = api.airframe(args.model)
    if args.json:
        print(json.dumps(desc, indent=2, allow_nan=False))
        return 0
    I = np.array(desc["inertia_kgm2"])
    lines = [f"notice       {n}" for n in desc["notices"]]
    lines += [
        f"model        {desc['source']}",
        f"mass         {desc['mass_kg']:.4g} kg   thrust/weight {_num(desc['thrust_to_weight'], '.2f')}",
        f"inertia      diag {np.round(np.diag(I), 7).tolist()} kg m^2",
        f"CoM          {np.round(desc['com_offset_m'], 4).tolist()} m from the body origin",
        f"integrator   {desc['integrator']}, dt {desc['timestep_s'] * 1e3:.3g} ms",
        f"state        {desc['state_dim']} tangent entries, {desc['input_dim']} inputs ({desc['actuation']})",
        f"rotor lag    {desc['rotor_lag']}",
        f"rotor drag   {_num(desc['rotor_drag_Nspm'], '.4g')} N s/m per rotor",
        "rotors       name       position [m]               spin  T range [N]      tau [s]",
    ]
    for r in desc["rotors"]:
        pos = ", ".join(f"{v:+.4f}" for v in r["position_m"])
        lines.append(
            f"             {r['name']:<10} ({pos})  {r['spin']:<4}  "
            f"{r['thrust_min_N']:.3g} .. {r['thrust_max_N']:.4g}   {r['motor_tau_s']:.3g}"
        )
    moments = [a for a in desc["actuators"] if a["kind"] == "moment"]
    for a in moments:
        w = np.round(a["wrench_per_ctrl"][3:], 8).tolist()
        lines.append(f"moment       {a['name']:<10} {w} N m per unit, ctrl {a['ctrl_range']}")
    lines.append("mixer        rows [F_z, tau_x, tau_y, tau_z] per unit of each control")
    for row, name in zip(desc["mixer"], ("F_z", "tau_x", "tau_y", "tau_z"), strict=True):
        lines.append(f"             {name:<6} " + "  ".join(f"{v:+.5g}" for v in row))
    lines.append(
        f"hover trim   {np.round(desc['hover_thrust_N'], 5).tolist()} N (controls "
        f"{np.round(desc['hover_ctrl'], 5).tolist()})"
    )
    lines.append(f"controllable {desc['controllable']}: {desc['controllability']}")
    lines.append("rotor loss   lost   what is left (rotors from 0, actuator order; margin: of the others' range)")
    lines += [f"             {','.join(map(str, e['lost'])):<6} {_loss_words(e)}" for e in desc["rotor_loss"]]
    print("\n".join(lines))


def _loss_words(e: dict) -> str:
    """One line for a :func:`quadmj.control.relaxed.loss_report` entry."""
    if e["verdict"] == "hover":
        return f"hover with yaw, margin {100 * e['hover_margin']:.0f} %"
    if e["verdict"] == "relaxed":
        r = e["relaxed"]
        line = (f"relaxed hover: spin {r['spin_rate_rad_s']:+.1f} rad/s, tilt {r['tilt_deg']:.1f} deg, "
                f"margin {100 * r['margin']:.0f} %")  # fmt: skip
        if e.get("reached") is False:  # it exists, but a loss in hover does not recover to it (on the model)
            line += (f"; not reached from hover (rehearsed on the model; {100 * e['headroom']:.0f} % of the range "
                     f"to spare until the spin builds)")  # fmt: skip
        return line
    return f"none: {e['reason']}"
    return 0
