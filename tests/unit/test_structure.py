"""No import circles among quadmj's modules (viz/ counted as the quadmj.viz it installs as).

Every ``import`` counts, also those inside functions (a deferred import still ties the two modules'
designs together). A circle is a strongly connected component of more than one module (Tarjan); a submodule
importing its own package is not an edge (the package is imported first anyway). The same rule as
``../shared/tools/check_structure.py``, which names viz/'s modules ``viz.*`` and so cannot follow an import
of ``quadmj.viz``.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
TOPS = {"quadmj": "quadmj", "viz": "quadmj.viz"}  # folder -> the package it installs as


def _modules() -> dict[str, Path]:
    out = {}
    for folder, pkg in TOPS.items():
        for p in (ROOT / folder).rglob("*.py"):
            parts = list(p.relative_to(ROOT / folder).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join([pkg, *parts])] = p
    return out


def _imports(mod: str, path: Path, known: set[str]) -> set[str]:
    pkg = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
    got = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                base = ".".join(up + ([base] if base else []))
            names = [base] + [f"{base}.{a.name}" for a in node.names]
        else:
            continue
        for n in names:
            while n and n not in known:
                n = n.rpartition(".")[0]
            if n and n != mod and not mod.startswith(n + "."):
                got.add(n)
    return got


def import_circles() -> list[list[str]]:
    """Every import circle among the modules of quadmj/ and viz/, each as its sorted module names."""
    mods = _modules()
    graph = {m: _imports(m, p, set(mods)) for m, p in mods.items()}
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_the_module_map_sees_the_cli_and_the_viewers() -> None:
    mods = _modules()
    assert {"quadmj.cli", "quadmj.cli.fly", "quadmj.cli.convex", "quadmj.viz.viser_app"} <= set(mods)
    # The checker sees a deferred import: fly hands `fly convex` to the convex module inside a function.
    assert "quadmj.cli.convex" in _imports("quadmj.cli.fly", mods["quadmj.cli.fly"], set(mods))


def test_no_import_circles() -> None:
    circles = import_circles()
    assert not circles, "import circles: " + "; ".join(" <-> ".join(c) for c in circles)


# The layers, top to bottom (a module imports only its own layer and those below it). What each package owns and
# may import is said in its __init__'s docstring; this is the part the code can check.
LAYERS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("the CLI", ("quadmj.cli", "quadmj.__main__")),
    ("callers: the API, the campaign, the bench, the export, the viewers",
     ("quadmj.api", "quadmj.bench", "quadmj.campaign", "quadmj.export", "quadmj.viz")),
    ("the flight", ("quadmj.flight",)),
    ("the roles", ("quadmj.control", "quadmj.estimation", "quadmj.guidance", "quadmj.sensors", "quadmj.faults",
                   "quadmj.faultspec", "quadmj.reference", "quadmj.reference_contact")),
    ("the plant", ("quadmj.plant",)),
)  # every other module (runlog, config + config_sections, errors, budget, metrics, telemetry, ...) lies below them all
# Edges that cross a layer upward on purpose, each with its reason.
ALLOWED_UP = {
    # the [guidance] section's keep-out zones are checked with the obstacle language's one parser
    ("quadmj.config_sections", "quadmj.guidance.obstacles"),
}


def layer_of(mod: str) -> tuple[int, str]:
    """(rank, name) of ``mod``'s layer: 0 the CLI, larger further down; the package root is a caller."""
    if mod == "quadmj":
        return 1, LAYERS[1][0]
    for rank, (name, prefixes) in enumerate(LAYERS):
        if any(mod == p or mod.startswith(p + ".") for p in prefixes):
            return rank, name
    return len(LAYERS), "infrastructure"


def layer_violations() -> list[str]:
    """Every import from a module to one in a layer above it (not in :data:`ALLOWED_UP`)."""
    mods = _modules()
    out = []
    for m, p in sorted(mods.items()):
        for n in sorted(_imports(m, p, set(mods))):
            if layer_of(n)[0] < layer_of(m)[0] and (m, n) not in ALLOWED_UP:
                out.append(f"{m} ({layer_of(m)[1]}) imports {n} ({layer_of(n)[1]})")
    return out


def test_imports_run_down_the_layers() -> None:
    bad = layer_violations()
    assert not bad, "imports up the layers:\n" + "\n".join(bad)


def test_the_layer_check_sees_an_upward_import(tmp_path, monkeypatch) -> None:
    # The check is not vacuous: the flight importing the CLI is caught (as the core once did for its planner).
    mods = _modules()
    fake = tmp_path / "sim.py"
    fake.write_text("from quadmj.cli.options import parse_vec3\n")
    got = _imports("quadmj.flight.sim", fake, set(mods))
    assert "quadmj.cli.options" in got and layer_of("quadmj.cli.options")[0] < layer_of("quadmj.flight.sim")[0]
    assert layer_of("quadmj.plant.linearize")[1] == "the plant" and layer_of("quadmj.runlog")[1] == "infrastructure"
    # the split modules sit in their parents' layers: the relaxed hover's equilibrium a role, the config's sections
    # below everything (they may not import the roles, bar the one edge in ALLOWED_UP)
    assert layer_of("quadmj.control.relaxed_equilibrium")[1] == "the roles"
    assert layer_of("quadmj.config_sections")[1] == "infrastructure"


# The one set-up: only these modules turn a config into a flight (prepare, FlightSetup, a flight's plant).
SETUP_MODULES = {"quadmj.flight.setup", "quadmj.flight.rundir"}


def hand_built_flights() -> list[str]:
    """Places outside :data:`SETUP_MODULES` that build a flight by hand: ``prepare(...)``, ``FlightSetup(...)``,
    or a flight's airframe loaded from its config (``Plant.from_path(cfg.run.model ...)``)."""
    out = []
    for m, p in sorted(_modules().items()):
        if m in SETUP_MODULES:
            continue
        for node in ast.walk(ast.parse(p.read_text())):
            if not isinstance(node, ast.Call):
                continue
            f = node.func
            name = f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) else ""
            arg0 = ast.unparse(node.args[0]) if node.args else ""
            if name in ("prepare", "FlightSetup") or (name == "from_path" and arg0.endswith("run.model")):
                out.append(f"{m}:{node.lineno}: {ast.unparse(node)[:80]}")
    return out


def test_flights_are_set_up_in_one_place() -> None:
    bad = hand_built_flights()
    assert not bad, "flights built by hand (use quadmj.flight.setup.build / load_plant):\n" + "\n".join(bad)


def test_the_cli_and_a_flight_import_none_of_what_only_other_work_needs(tmp_path) -> None:
    """``quadmj --help`` (every command's parse, before its work), then a hover without a recording, load none of the
    libraries other work imports when it needs them: the plan's solvers, the sweep's Dask, the viewers, pandas, the
    ODE integrator, and the LP solver of a lost rotor's margins (scipy.integrate and scipy.optimize, with the
    scipy.spatial they pull in: 0.2 s of every start each, measured)."""
    import subprocess
    import sys

    heavy = ["scipy.integrate", "scipy.optimize", "scipy.spatial", "pandas", "rerun", "cvxpy", "clarabel",
             "matplotlib", "distributed", "viser"]  # fmt: skip
    loaded = f"sorted({heavy!r} & sys.modules.keys())"
    code = (f"import sys; import quadmj, quadmj.cli as c; c.build_parser(); print({loaded})"
            f"; r = quadmj.fly('hover', duration=0.5, recording=False, out={str(tmp_path / 'r')!r})"
            f"; print(r.status, {loaded})")  # fmt: skip
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True, timeout=600)
    assert out.stdout.split("\n")[:2] == ["[]", "ok []"], out.stdout
