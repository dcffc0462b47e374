"""The cached reader venvs (tests/venvs.py): a killed build is rebuilt, parallel runs build once."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

CHILD = textwrap.dedent('''
    import json, os, sys, time
    sys.path.insert(0, {tests!r})
    from venvs import cached_env

    def build(env_dir):
        with open(os.path.join({tmp!r}, "builds"), "a") as f:
            f.write(f"{{os.getpid()}}\\n")
        (env_dir / "half-built").write_text("x")
        time.sleep(float(sys.argv[1]))
        return {{"pid": os.getpid()}}

    print(json.dumps(cached_env("t", ["key"], build, venv_args=["--without-pip"])))
''')


def _child(tmp_path: Path, sleep: float) -> subprocess.Popen:
    script = tmp_path / "child.py"
    script.write_text(CHILD.format(tests=str(Path(__file__).parent), tmp=str(tmp_path)))
    env = {**os.environ, "MIRRORGEN_TEST_ENV_CACHE": str(tmp_path / "cache")}
    return subprocess.Popen([sys.executable, script, str(sleep)], stdout=subprocess.PIPE, text=True, env=env)


def _builds(tmp_path: Path) -> list[str]:
    f = tmp_path / "builds"
    return f.read_text().split() if f.exists() else []


def test_killed_build_is_rebuilt_and_parallel_runs_build_once(tmp_path):
    killed = _child(tmp_path, 60)
    deadline = time.monotonic() + 60
    while not _builds(tmp_path):
        assert time.monotonic() < deadline and killed.poll() is None
        time.sleep(0.05)
    killed.send_signal(signal.SIGKILL)
    killed.wait()
    (env_dir,) = [p for p in (tmp_path / "cache").iterdir() if p.is_dir()]
    assert (env_dir / "half-built").exists() and not (env_dir / "mirrorgen-env.json").exists()

    a, b = _child(tmp_path, 1.0), _child(tmp_path, 1.0)
    outs = [json.loads(p.communicate(timeout=120)[0]) for p in (a, b)]
    assert [p.returncode for p in (a, b)] == [0, 0]
    assert len(_builds(tmp_path)) == 2                       # the killed one, then exactly one more
    assert outs[0]["pid"] == outs[1]["pid"] == int(_builds(tmp_path)[1])
    assert sorted(o["cached"] for o in outs) == [False, True]
    assert outs[0]["python"] == str(env_dir / "bin" / "python") and Path(outs[0]["python"]).exists()
    marker = json.loads((env_dir / "mirrorgen-env.json").read_text())
    assert marker["pid"] == outs[0]["pid"] and "cached" not in marker
