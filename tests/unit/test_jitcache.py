"""numba's cache across the role modules (quadmj.jitcache): every compiled module shares one source stamp.

numba keys a cached function by its own file only; the loop inlines the estimator's, the controller's and the
plant's compiled steps, so a change to any of them must invalidate the loop's cache too. These tests hold the
group complete (every module that compiles is in it) and the stamp sensitive to every member.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest

from quadmj import jitcache

ROOT = Path(jitcache.__file__).resolve().parent


def test_every_module_with_compiled_code_is_in_the_cache_group() -> None:
    compiled = set()
    for p in ROOT.rglob("*.py"):
        text = p.read_text()
        # a decorated function, or one compiled by a call (``njit(f)``, as the bench compiles the filter's steps)
        if re.search(r"^@njit\b|\bnjit\(_?[a-z]\w*\)", text, re.M) or "mjc." in text and "@njit" in text:
            compiled.add(p.relative_to(ROOT).as_posix())
    # mjc.py declares the externals every compiled function calls; faults.py and estimation/pack.py hold enums the
    # compiled code folds in.
    assert compiled <= set(jitcache.COMPILED), sorted(compiled - set(jitcache.COMPILED))
    assert {"plant/mjc.py", "faults.py", "estimation/pack.py"} <= set(jitcache.COMPILED)
    for f in jitcache.COMPILED:
        assert (ROOT / f).is_file(), f


def test_no_module_uses_numbas_own_cache_decorator() -> None:
    """``numba.njit(cache=True)`` directly would key the cache by its own file: compiled code uses jitcache.njit."""
    for p in ROOT.rglob("*.py"):
        if p.name == "jitcache.py":
            continue
        assert not re.search(r"from numba import .*\bnjit\b|numba\.njit", p.read_text()), p


@pytest.mark.parametrize("member", list(jitcache.COMPILED))
def test_the_group_stamp_changes_with_any_member(member: str, tmp_path, monkeypatch) -> None:
    """Editing one member (here: a copy of the group with one byte appended to that member) changes the stamp."""
    files = []
    for f in jitcache.COMPILED:
        dst = tmp_path / f
        dst.parent.mkdir(parents=True, exist_ok=True)
        dst.write_bytes((ROOT / f).read_bytes())
        files.append(str(dst))
    monkeypatch.setattr(jitcache, "_FILES", tuple(files))
    before = jitcache.group_stamp()
    with open(tmp_path / member, "ab") as fh:
        fh.write(b"\n# edited\n")
    os.utime(tmp_path / member, ns=(1, 1))  # a different mtime too, as an editor leaves it
    assert jitcache.group_stamp() != before


def test_an_index_naming_a_type_the_code_no_longer_has_is_read_as_empty(tmp_path: Path) -> None:
    """An on-disk index written by code with a type this code lacks is stale: read as empty (recompiled), not raised.

    numba unpickles the index (which pickles the compiled signatures' types) before it checks the source stamp;
    without the tolerant loader a renamed record of a pack raised ``AttributeError`` at import.
    """
    import pickle
    import sys

    from numba.core import caching

    mod = sys.modules[jitcache.__name__]
    gone = type("RecordThatWasRenamed", (), {"__module__": mod.__name__})
    mod.RecordThatWasRenamed = gone
    try:
        payload = pickle.dumps(("stamp", {("sig",): gone}))
    finally:
        del mod.RecordThatWasRenamed
    index = caching.IndexDataCacheFile(cache_path=str(tmp_path), filename_base="f", source_stamp="stamp")
    with open(index._index_path, "wb") as f:
        pickle.dump(index._version, f, protocol=-1)
        f.write(payload)
    assert index._load_index() == {}


@pytest.mark.parametrize("given, expect", [(None, "1"), ("2", "2"), ("3", "3")])
def test_llvm_level_is_o1_unless_the_user_set_numba_opt(given: str | None, expect: str) -> None:
    """quadmj compiles at -O1 (the loop's speed at a quarter less compile time); a NUMBA_OPT the user set is kept.

    In a fresh process: numba reads its level at import, so the level must hold after jitcache's import and after
    numba's own re-read of the environment (``reload_config``, which its compiler calls before every compile).
    """
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "NUMBA_OPT"}
    if given is not None:
        env["NUMBA_OPT"] = given
    code = ("import os, numba, quadmj.jitcache; from numba.core import config; config.reload_config(); "
            "print(int(numba.config.OPT), os.environ['NUMBA_OPT'])")  # fmt: skip
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True).stdout
    assert out.split() == [expect, expect], out
    assert jitcache.OPT_LEVEL == 1
