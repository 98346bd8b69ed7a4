"""The rangebody binary: where it is, and running it.

The wheel installs the binary into the environment's scripts folder (``bin/`` of a venv), as
ruff's wheel does; a source checkout finds ``target/release/rangebody``. ``RANGEBODY_BIN``
names another one.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path
from typing import Any, Iterable, Mapping, Optional, Sequence


class RangebodyError(RuntimeError):
    """A command of the binary failed; the message is its one-line error."""

    def __init__(self, message: str, command: Sequence[str] = (), result: Optional[dict] = None):
        super().__init__(message)
        self.command = list(command)
        self.result = result or {}


def find_binary() -> str:
    """The path of the ``rangebody`` binary this package runs.

    In order: ``$RANGEBODY_BIN``; the scripts folder of this Python environment (where
    ``pip install`` put it); ``rangebody`` on ``PATH``; ``target/release/rangebody`` of the
    source tree this package lies in.
    """
    env = os.environ.get("RANGEBODY_BIN")
    if env:
        return env
    exe = "rangebody" + (".exe" if sys.platform == "win32" else "")
    candidates = []
    for scheme in (sysconfig.get_default_scheme(), f"{os.name}_user"):
        try:
            candidates.append(Path(sysconfig.get_path("scripts", scheme)) / exe)
        except KeyError:
            pass
    for c in candidates:
        if c.is_file():
            return str(c)
    on_path = shutil.which(exe)
    if on_path:
        return on_path
    tree = Path(__file__).resolve().parents[2] / "target" / "release" / exe
    if tree.is_file():
        return str(tree)
    raise FileNotFoundError(
        "the rangebody binary was not found: `pip install .` installs it, or set RANGEBODY_BIN"
    )


def flags(options: Mapping[str, Any]) -> list:
    """Command-line flags of keyword arguments: ``voxel=1.0`` → ``--voxel 1.0``,
    ``joint=["ankle:20", "mtp:20"]`` → ``--joint ankle:20 --joint mtp:20``, ``force=True`` →
    ``--force``, ``param={"iterations": 40}`` → ``--param iterations=40``."""
    out = []
    for key, value in options.items():
        if value is None or value is False:
            continue
        flag = "--" + key.replace("_", "-")
        if key == "param":
            for k, v in dict(value).items():
                out += ["--param", f"{k}={_word(v)}"]
        elif value is True:
            out.append(flag)
        elif isinstance(value, (list, tuple)):
            for v in value:
                out += [flag, _word(v)]
        else:
            out += [flag, _word(value)]
    return out


def _word(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    return str(v)


def run_json(args: Iterable[str]) -> dict:
    """Runs ``rangebody ARGS --json --quiet`` and returns its JSON object; raises
    :class:`RangebodyError` with the binary's error when it fails."""
    cmd = [find_binary(), "--quiet", *map(str, args), "--json"]
    p = subprocess.run(cmd, capture_output=True, text=True)
    try:
        result = json.loads(p.stdout) if p.stdout.strip() else {}
    except json.JSONDecodeError:
        result = {}
    if p.returncode != 0 or result.get("ok") is False:
        raise RangebodyError(_message(p, result), cmd, result)
    return result


def run_plain(args: Iterable[str]) -> str:
    """Runs ``rangebody --quiet ARGS`` (a command without ``--json``); returns stdout."""
    cmd = [find_binary(), "--quiet", *map(str, args)]
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        raise RangebodyError(_message(p, {}), cmd)
    return p.stdout


def _message(p: subprocess.CompletedProcess, result: dict) -> str:
    if result.get("error"):
        return str(result["error"])
    lines = [l for l in p.stderr.strip().splitlines() if l.strip()]
    line = lines[-1] if lines else f"exit code {p.returncode}"
    return line.removeprefix("rangebody: error: ")
