"""jamctl keeps its caches at interpreter exit instead of freeing them (jamctl/teardown.py)."""

import os
import subprocess
import sys
import textwrap

import pytest

# a stand-in jamctl module whose cache holds an object that says when it is freed
PROBE = textwrap.dedent(
    """
    import functools, sys, types
    import jamctl

    class Probe:
        def __del__(self):
            print("freed", flush=True)

    module = types.ModuleType("jamctl._probe")
    module.held = functools.cache(lambda key: key)
    sys.modules["jamctl._probe"] = module
    module.held(Probe())
    print("done", flush=True)
    """
)


@pytest.mark.parametrize("free, freed", [(None, False), ("1", True)])
def test_caches_are_kept_at_exit_unless_asked(free, freed):
    env = {k: v for k, v in os.environ.items() if k != "JAMCTL_FREE_AT_EXIT"}
    if free is not None:
        env["JAMCTL_FREE_AT_EXIT"] = free
    r = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == (["done", "freed"] if freed else ["done"])


def test_keep_caches_adds_one_reference_to_each_cache():
    from jamctl import teardown
    from jamctl.discretise import layer

    found = teardown.caches()
    assert any(c is layer.layer_dae for c in found)
    before = [sys.getrefcount(c) for c in found]
    assert teardown.keep_caches() == len(found)
    assert [sys.getrefcount(c) for c in found] == [b + 1 for b in before]
