"""``quadmj export``: the LQG step as dependency-free C (``export c``), run on an emulated Cortex-M4F (``export m4``).

``quadmj export c --model M (--scenario S | --plan FILE) --out DIR [--float32|--float64] [--gains auto|table|dare]``
writes the C99 sources, header and Makefile of :mod:`quadmj.export.cgen`; ``quadmj fly S --controller c:DIR``
flies them against MuJoCo (:mod:`quadmj.export.sil`). ``quadmj export m4 DIR --trace FILE`` builds the step for the
STM32F405, runs the trace's first steps on ``qemu-system-arm -M netduinoplus2``, compares the commands with the host
float32 build, counts the instructions of each step exactly and writes ``DIR/target.json``
(:mod:`quadmj.export.target`).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from quadmj.cli.options import add_flight_options, scenario_from_args
from quadmj.errors import ConfigError

__all__ = ["register", "run_c", "run_m4", "run_qoco", "fly_controller"]


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``export`` subcommand (``export c``, ``export m4``)."""
    p = sub.add_parser("export", help="the LQG step as dependency-free C for a microcontroller (and its emulated run)")
    ex = p.add_subparsers(dest="target", required=True)
    c = ex.add_parser("c", help="write C99 of the EKF + TVLQR step of an airframe and a flight")
    src = c.add_mutually_exclusive_group()
    src.add_argument("--scenario", default=None, help="shipped scenario or TOML path (default hover)")
    src.add_argument("--plan", default=None, metavar="FILE", help="a plan JSON (quadmj plan --out) as the reference")
    add_flight_options(c)
    real = c.add_mutually_exclusive_group()
    real.add_argument("--float32", dest="real", action="store_const", const="float32",
                      help="single precision (default; the Cortex-M4F's FPU)")  # fmt: skip
    real.add_argument("--float64", dest="real", action="store_const", const="float64", help="double precision")
    c.set_defaults(real="float32")
    c.add_argument("--gains", choices=("auto", "table", "dare"), default="auto",
                   help="TVLQR gain table along the reference, the hover DARE gain, or auto (the table when it fits "
                   "the flash budget)")  # fmt: skip
    c.add_argument("--budget-kb", type=float, default=160.0, help="flash for the tables, float32 [KB] (default 160)")
    c.add_argument("--out", required=True, help="directory to write (its generated files are replaced)")
    c.set_defaults(func=run_c)
    m = ex.add_parser("m4", help="build an export for the STM32F405, run it on QEMU, compare and count")
    m.add_argument("dir", help="a `quadmj export c --float32` directory")
    m.add_argument("--trace", required=True, help="a sensor trace (.npz) recorded by quadmj fly --controller --trace")
    m.add_argument("--steps", type=int, default=500, help="trace steps run on the target (default 500)")
    m.add_argument("--count", type=int, default=10, help="steps counted instruction by instruction (default 10)")
    m.set_defaults(func=run_m4)
    g = ex.add_parser("qoco", help="build `quadmj plan --codegen DIR`'s C for a Cortex-M4F, solve it on QEMU, count")
    g.add_argument("dir", help="a `quadmj plan --codegen` directory")
    g.add_argument("--machine", choices=("netduinoplus2", "mps2-an386"), default="netduinoplus2",
                   help="QEMU machine: the STM32F405 (128 KB SRAM) or the MPS2 AN386 (Cortex-M4F, 4 MB)")  # fmt: skip
    g.add_argument("--single", action="store_true", help="QOCO in single precision (QOCO_SINGLE_PRECISION)")
    g.set_defaults(func=run_qoco)


def run_c(args: argparse.Namespace) -> int:
    """Write the C directory; print what was generated."""
    from quadmj.export.cgen import export_c

    plan = None
    extra: list[str] = []
    if args.plan is not None:
        from quadmj.guidance.plan import Plan

        try:
            plan = Plan.from_dict(json.loads(Path(args.plan).read_text()))
        except (OSError, ValueError) as exc:
            raise ConfigError(f"--plan {args.plan}: {exc}") from None
        extra = ['reference.kind="plan"']
        if args.duration is None:
            extra.append(f"run.duration={plan.tf + 1.5!r}")
    name = args.scenario if args.scenario is not None else (None if plan is not None else "hover")
    cfg = scenario_from_args(name, args, extra)
    if not args.budget_kb > 0:
        raise ConfigError(f"--budget-kb must be > 0, got {args.budget_kb:g}")
    info = export_c(cfg, args.out, real=args.real, mode=args.gains, plan=plan,
                    budget_bytes=int(args.budget_kb * 1024))  # fmt: skip
    tb = info["table_bytes"]
    print(f"{cfg.name}: {Path(info['model']).name}, {info['n'] * info['dt']:g} s at {1 / info['dt']:g} Hz, "
          f"{info['real']}: NS={info['ns']} NX={info['nx']} NU={info['nu']} NZ={info['nz']}")  # fmt: skip
    for note in info["notes"] + info["notices"]:
        print(f"  {note}")
    print(f"  tables: reference {tb['reference']} B + gains {tb['gains']} B = {tb['total']} B")
    print(f"C sources: {args.out} (make -C {args.out} host | cortex-m4)")
    return 0


def run_m4(args: argparse.Namespace) -> int:
    """Run an export on the emulated STM32F405; print sizes, the match with the host and the instructions per step."""
    from quadmj.export.target import emulate

    rep = emulate(args.dir, args.trace, steps=args.steps, count=args.count)
    print(f"STM32F405 (QEMU netduinoplus2), {rep['steps']} trace steps:")
    print(f"  commands vs host float32: max |diff| {rep['max_abs_diff']:.3g} (relative {rep['max_rel_diff']:.3g})")
    print(f"  flash {rep['flash_bytes']} B (tables {rep['table_flash_bytes']} B), RAM {rep['ram_bytes']} B "
          f"(context {rep['ctx_bytes']} B, stack {rep['stack_bytes']} B)")
    print(f"  instructions per step: mean {rep['instructions_mean']:.0f}, max {rep['instructions_max']} "
          f"-> {rep['step_us_max']:.0f} us at 168 MHz ({rep['cycles_per_instruction']} cycles/instruction)")
    print(f"report: {Path(args.dir) / 'target.json'}")
    return 0


def run_qoco(args: argparse.Namespace) -> int:
    """Solve a ``plan --codegen`` problem on an emulated Cortex-M4F; print its status, sizes and instructions."""
    from quadmj.export.guidance_m4 import run_codegen_m4

    r = run_codegen_m4(args.dir, single=args.single, machine=args.machine)
    (Path(args.dir) / f"m4_{args.machine}{'_f32' if args.single else ''}.json").write_text(json.dumps(r, indent=2))
    if "ram_overflow_bytes" in r:
        print(f"{args.machine}: the problem's data and QOCO's statics overflow the SRAM by {r['ram_overflow_bytes']} B "
              "(it does not link)")  # fmt: skip
        return 1
    print(f"{args.machine}, QOCO {r['precision']} precision: flash {r['flash_bytes']} B (solver and problem)")
    if "malloc_failed" in r:
        print(f"  QOCO's workspace does not fit: an allocation of {r['malloc_failed']:.0f} B failed")
        return 1
    print(f"  status {r.get('status', float('nan')):.0f} (1 = solved) in {r.get('iterations', 0):.0f} iterations, "
          f"lossless gap {r.get('lossless_gap', float('nan')):.3g}; RAM {r['ram_bytes']} B (heap "
          f"{r.get('heap_bytes', 0):.0f} B)")  # fmt: skip
    print(f"  instructions per solve {r['instructions']} -> {r['step_ms']:.1f} ms at 168 MHz "
          f"({r['cycles_per_instruction']} cycles/instruction)")  # fmt: skip
    return 0


def fly_controller(args: argparse.Namespace, opts: dict) -> int:
    """``quadmj fly SCENARIO --controller c:DIR``: the SIL flight; prints the summary like any flight's.

    The run directory also holds ``sensor_trace.npz`` (what the step saw and sent), the input of ``export m4``.
    """
    from quadmj.cli.flight import REQUEST_KEYS, summary_table
    from quadmj.export.sil import fly_sil, parse_controller
    from quadmj.flight.setup import FlightRequest, resolve

    if args.replan:
        raise ConfigError("--replan re-plans in flight; the C step flies the tables it was generated with")
    if opts.get("viewer", "none") != "none":
        raise ConfigError("--controller flies without a live viewer (replay the run with quadmj view)")
    d = parse_controller(args.controller)
    res = resolve(FlightRequest(scenario=args.scenario, **{k: opts[k] for k in REQUEST_KEYS}))
    m = fly_sil(res.cfg, controller_dir=d, out=args.out, extra_meta=res.meta)
    print(f"{res.cfg.name}: C step of {d} (software in the loop), {res.cfg.run.duration:g} s at "
          f"{1 / res.cfg.run.control_dt:g} Hz")  # fmt: skip
    print(summary_table(m, res.fault))
    print(f"run directory: {m['run_dir']}")
    return 0 if m["status"] == "ok" else 1
