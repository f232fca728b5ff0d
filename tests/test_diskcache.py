"""jamctl.diskcache: small CasADi Functions stored on disk, keyed by the model's source."""

import os
import subprocess
import sys

import casadi as ca
import numpy as np
import pytest
from conftest import PROBLEMS

from jamctl import diskcache


def _builder(calls):
    def build():
        calls.append(1)
        x = ca.SX.sym("x", 2)
        return ca.Function("probe", [x], [ca.sin(x) * x[0]])

    return build


def test_stored_then_loaded_then_rebuilt_when_corrupted(tmp_path, monkeypatch):
    monkeypatch.setenv("JAMCTL_CACHE_DIR", str(tmp_path))
    calls = []
    f1 = diskcache.function("probe", (1,), _builder(calls))
    (path,) = tmp_path.glob("*.casadi")
    f2 = diskcache.function("probe", (1,), _builder(calls))
    assert calls == [1]  # the second came from the file
    x = np.array([0.3, -2.0])
    np.testing.assert_array_equal(np.array(f2(x)), np.array(f1(x)))
    path.write_text(path.read_text()[:100])  # truncated
    f3 = diskcache.function("probe", (1,), _builder(calls))
    assert calls == [1, 1]
    np.testing.assert_array_equal(np.array(f3(x)), np.array(f1(x)))
    assert diskcache._load(path, diskcache._checked(tmp_path), "probe") is not None  # replaced
    left = sorted(p.name for p in tmp_path.iterdir())
    assert left == sorted([path.name, ".key"])  # no temporary file left


def test_off_and_unwritable_directories_just_build(tmp_path, monkeypatch):
    calls = []
    monkeypatch.setenv("JAMCTL_CACHE_DIR", "off")
    assert diskcache.directory() is None
    diskcache.function("probe", (1,), _builder(calls))
    blocked = tmp_path / "file"
    blocked.write_text("not a directory")
    monkeypatch.setenv("JAMCTL_CACHE_DIR", str(blocked / "cache"))
    assert diskcache.function("probe", (1,), _builder(calls)).name() == "probe"
    assert calls == [1, 1]


def test_the_key_covers_arguments_versions_and_the_model_source(monkeypatch):
    k = diskcache.key("cell", "planar", 1.0)
    assert k == diskcache.key("cell", "planar", 1.0)
    assert k not in (diskcache.key("cell", "planar", 1.5), diskcache.key("cell", "full", 1.0))
    diskcache._source_digest.cache_clear()
    monkeypatch.setattr(ca, "__version__", "0.0.0")
    assert diskcache.key("cell", "planar", 1.0) != k
    monkeypatch.undo()
    diskcache._source_digest.cache_clear()
    assert diskcache.key("cell", "planar", 1.0) == k
    sources = [p.name for sub in diskcache.SOURCES for p in (diskcache._PACKAGE / sub).glob("*.py")]
    assert {"equations.py", "strain.py", "layer.py"} <= set(sources)


@pytest.mark.parametrize("scene, t_end", [("layered_disordered_band", 400.0),
                                          ("fig4_double_reversal", 1200.0)])  # fmt: skip
def test_outputs_are_the_same_bit_for_bit_cold_warm_and_off(tmp_path, scene, t_end):
    """Three processes (a cold cache, a warm one, none) write the same bytes; the runs are
    shortened (past the reversals), which changes nothing for the comparison."""

    def run(cache, out):
        env = {**os.environ, "JAMCTL_CACHE_DIR": str(cache)}
        r = subprocess.run(
            [sys.executable, "-m", "jamctl.cli", "run", str(PROBLEMS / f"{scene}.toml"),
             "--out", str(out), "--quiet", "--set", "cells=16", "--set", f"loading.t_end={t_end}"],
            capture_output=True, text=True, env=env,
        )  # fmt: skip
        assert r.returncode == 0, r.stderr
        return (out / "timeseries.csv").read_bytes()

    cache = tmp_path / "cache"
    cold = run(cache, tmp_path / "cold")
    assert any(cache.glob("*.casadi"))
    assert run(cache, tmp_path / "warm") == cold
    assert run("off", tmp_path / "off") == cold


# ---- the threat model: only what jamctl wrote for this user is ever deserialised -------------
def _entry(tmp_path, monkeypatch):
    """A fresh cache in tmp_path with the probe stored; returns (path of its entry, calls)."""
    monkeypatch.setenv("JAMCTL_CACHE_DIR", str(tmp_path))
    diskcache._checked.cache_clear()
    calls = []
    diskcache.function("probe", (1,), _builder(calls))
    (path,) = tmp_path.glob("*.casadi")
    return path, calls


def _other_probe():
    x = ca.SX.sym("x", 2)
    return ca.Function("probe", [x], [100 * x])  # same name, other values: a planted change


def test_a_planted_entry_is_never_loaded(tmp_path, monkeypatch):
    path, calls = _entry(tmp_path, monkeypatch)
    x = np.array([0.3, -2.0])
    good = np.array(_builder([])()(x))
    plain = _other_probe().serialize()
    forged = diskcache._MAGIC + diskcache._sha(plain.encode()).hexdigest().encode() + b"\n"
    for text in (plain.encode(), forged + plain.encode()):  # no digest; a digest without the key
        path.write_bytes(text)
        np.testing.assert_array_equal(
            np.array(diskcache.function("probe", (1,), _builder(calls))(x)), good
        )
    assert len(calls) == 3  # rebuilt each time, and the planted file replaced by jamctl's own
    assert diskcache._load(path, diskcache._checked(tmp_path), "probe") is not None


def test_native_code_is_never_deserialised_even_with_a_valid_digest(tmp_path, monkeypatch):
    """An entry holding a CasADi ``external`` (a shared library loaded at deserialisation) is
    refused by its class, before CasADi sees it, even if its digest were right."""
    import shutil

    if shutil.which("gcc") is None:
        pytest.skip("no C compiler to build a shared library")
    path, calls = _entry(tmp_path, monkeypatch)
    src = tmp_path / "gen.c"
    _other_probe().generate(str(src.name))
    shutil.move(src.name, src)
    lib = tmp_path / "gen.so"
    subprocess.run(["gcc", "-shared", "-fPIC", str(src), "-o", str(lib)], check=True)
    payload = ca.external("probe", str(lib)).serialize().encode()
    secret = diskcache._checked(tmp_path)
    path.write_bytes(diskcache._MAGIC + diskcache._digest(secret, payload).encode() + b"\n"
                     + payload)  # fmt: skip
    assert not diskcache._safe_payload(payload)
    assert diskcache._load(path, secret, "probe") is None
    diskcache.function("probe", (1,), _builder(calls))
    assert len(calls) == 2


def test_fifo_link_and_oversized_entries_are_not_read(tmp_path, monkeypatch):
    path, calls = _entry(tmp_path, monkeypatch)
    path.unlink()
    os.mkfifo(path)  # used to hang every run
    diskcache.function("probe", (1,), _builder(calls))
    path.unlink()
    path.symlink_to("/dev/zero")  # used to read until MemoryError
    diskcache.function("probe", (1,), _builder(calls))
    assert not path.is_symlink()  # replaced by a regular entry
    big = path.read_bytes() + b"a" * (diskcache.MAX_ENTRY + 1)
    path.write_bytes(big)
    diskcache.function("probe", (1,), _builder(calls))
    assert len(calls) == 4


def test_a_shared_or_foreign_directory_turns_the_cache_off(tmp_path, monkeypatch):
    import logging

    class Records(logging.Handler):
        messages: list = []

        def emit(self, record):
            self.messages.append(record.getMessage())

    seen = Records()
    logger = logging.getLogger("jamctl")
    logger.addHandler(seen)
    monkeypatch.setattr(logger, "disabled", False)
    monkeypatch.setattr(logger, "level", logging.WARNING)  # as if no --quiet ran before
    shared = tmp_path / "shared"
    shared.mkdir()
    shared.chmod(0o777)  # a world-writable JAMCTL_CACHE_DIR
    monkeypatch.setenv("JAMCTL_CACHE_DIR", str(shared))
    diskcache._checked.cache_clear()
    calls = []
    diskcache.function("probe", (1,), _builder(calls))
    diskcache.function("probe", (1,), _builder(calls))
    assert calls == [1, 1] and not any(shared.iterdir()) and diskcache.directory() is None
    assert sum("disk cache off" in m and "writable by group or others" in m
               for m in seen.messages) == 1  # fmt: skip
    if os.getuid() == 0:  # as root: a directory owned by another user
        foreign = tmp_path / "foreign"
        foreign.mkdir(mode=0o700)
        os.chown(foreign, 12345, 12345)
        monkeypatch.setenv("JAMCTL_CACHE_DIR", str(foreign))
        diskcache.function("probe", (1,), _builder(calls))
        assert len(calls) == 3 and any("owned by another user" in m for m in seen.messages)
    logger.removeHandler(seen)
    diskcache._checked.cache_clear()
