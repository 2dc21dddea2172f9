"""The dependency rules of ARCHITECTURE.md, checked by reading every import."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
OURS = ("sim", "drivers", "roomhear_svc")
DRIVERS_MAY_USE = (
    "roomhear_svc.contracts",
    "roomhear_svc.transport",
    "roomhear_svc.registry",
    "roomhear_svc.measurement",
    "roomhear_svc.estimation.toa",
    "roomhear_svc.geometry",
)


def imports(package: str) -> list[tuple[str, str]]:
    out = []
    for path in (ROOT / package).rglob("*.py"):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                out += [(str(path.relative_to(ROOT)), a.name) for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                # `from pkg import name` may import a module: count pkg.name
                out += [(str(path.relative_to(ROOT)), f"{node.module}.{a.name}") for a in node.names]
    return out


def test_sim_imports_nothing_of_ours():
    bad = [(f, m) for f, m in imports("sim") if m.split(".")[0] in OURS and not m.startswith("sim")]
    assert bad == []


def test_roomhear_svc_never_imports_drivers_or_sim():
    bad = [(f, m) for f, m in imports("roomhear_svc") if m.split(".")[0] in ("drivers", "sim")]
    assert bad == []


def test_drivers_use_only_the_contracts_side_of_roomhear_svc():
    bad = [
        (f, m)
        for f, m in imports("drivers")
        if m.startswith("roomhear_svc") and not any(m == p or m.startswith(p + ".") for p in DRIVERS_MAY_USE)
    ]
    assert bad == []


def is_sim_backend(path: str) -> bool:
    """A sim backend, or what the sim backends of a family share (``drivers/can/odrive_sim.py``)."""
    name = Path(path).name
    return ("/backends/" in path and name == "sim.py") or name.endswith("_sim.py")


def test_only_sim_backends_and_the_world_service_import_the_simulator():
    """A hardware backend runs on a rig as it runs in CI: it cannot reach into the simulation."""
    users = {f for f, m in imports("drivers") if m.split(".")[0] == "sim"}
    bad = sorted(f for f in users if not is_sim_backend(f) and not f.startswith("drivers/world/"))
    assert bad == []
    assert "drivers/can/odrive_sim.py" in users  # the simulated ODrive axes the odrive_can_sim backends start


def test_keys_are_built_and_parsed_in_one_module():
    from roomhear_svc.contracts import keys

    assert keys.verb("rh1", "arms", "set") == "roomhear/rh1/arms/set"
    assert keys.service_of(keys.verb("rh1", "arms", "set")) == "arms"
    assert keys.service_of(keys.alive("rh1", "audio")) == "audio"
    assert keys.every("rh1", "safety") == "roomhear/rh1/*/safety"
    import pytest

    with pytest.raises(ValueError, match="key_expr"):
        keys.service_of("elsewhere/rh1/arms/set")
    inline = []
    for base in ("roomhear_svc", "drivers", "sim"):
        for f in (ROOT / base).rglob("*.py"):
            if f.name != "keys.py" and 'f"roomhear/' in f.read_text():
                inline.append(str(f.relative_to(ROOT)))
    assert not inline, f"key expressions built inline: {inline}"


def module_graph() -> dict[str, set[str]]:
    """Our modules and the modules of ours each imports, anywhere in it (deferred and TYPE_CHECKING too)."""
    paths = {}
    for package in OURS:
        for path in (ROOT / package).rglob("*.py"):
            parts = path.relative_to(ROOT).with_suffix("").parts
            paths[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path

    def ours(name: str) -> str | None:
        while name and name not in paths:
            name = name.rpartition(".")[0]
        return name or None

    graph: dict[str, set[str]] = {m: set() for m in paths}
    for mod, path in paths.items():
        here = mod.split(".") if path.name == "__init__.py" else mod.split(".")[:-1]
        for node in ast.walk(ast.parse(path.read_text())):
            names: list[str] = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    base = ".".join(here[: len(here) - node.level + 1] + ([base] if base else []))
                names = [base] + [f"{base}.{a.name}" for a in node.names]
            graph[mod] |= {t for t in map(ours, names) if t is not None and t != mod}
    return graph


def test_no_import_cycle_among_our_modules():
    graph = module_graph()
    cycles = []
    state: dict[str, int] = {}  # 1: on the path, 2: done

    def visit(m: str, path: list[str]) -> None:
        state[m] = 1
        for t in sorted(graph[m]):
            if state.get(t) == 1:
                cycles.append(path[path.index(t) :] + [t])
            elif t not in state:
                visit(t, [*path, t])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [m])
    assert cycles == []


def test_no_function_of_ours_is_longer_than_a_screen():
    """80 lines: a function longer than that holds several ideas, and reads as none of them."""
    long = []
    for package in OURS:
        for path in (ROOT / package).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                    n = (node.end_lineno or node.lineno) - node.lineno + 1
                    if n > 80:
                        long.append((str(path.relative_to(ROOT)), node.name, n))
    assert long == []


def test_diagnostics_go_through_logging_outside_the_cli():
    """A rig's logs can be filtered by component only if nothing but the CLI prints to a stream itself."""
    bad = []
    for package in OURS:
        for path in (ROOT / package).rglob("*.py"):
            if path == ROOT / "roomhear_svc" / "cli.py":
                continue
            for node in ast.walk(ast.parse(path.read_text())):
                is_print = isinstance(node, ast.Call) and getattr(node.func, "id", None) == "print"
                if is_print and any(k.arg == "file" for k in node.keywords):
                    bad.append(f"{path.relative_to(ROOT)}:{node.lineno}")
    assert bad == []
