"""What the command line needs around a run: output paths checked before the first step,
Ctrl-C that stops after the step in flight, the convergence report, and the one error
surface (``octoflex: error: ...`` on one line, exit status 2 for a bad input, 1 for a run
that failed, 130 for an interrupted one)."""

from __future__ import annotations

import argparse
import math
import os
import signal
import sys
import threading
from pathlib import Path

import numpy as np

from .errors import ConvergenceError, DivergenceError, InputError, InternalError, OctoflexError

EXIT_INPUT, EXIT_FAILED, EXIT_INTERRUPTED = 2, 1, 130


# ---------------------------------------------------------------- arguments

def count(text: str) -> int:
    """argparse type: a whole number >= 0 (steps, levels, repeats, seeds)."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 0, got {text!r}")
    return v


def finite(text: str) -> float:
    """argparse type: a finite number."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return v


def positive(text: str) -> float:
    """argparse type: a finite number > 0 (a time step, a scale)."""
    v = finite(text)
    if v <= 0:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}")
    return v


def at_least_one(text: str) -> int:
    """argparse type: a whole number >= 1 (steps, repeats, rounds)."""
    v = count(text)
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {text!r}")
    return v


MAX_LEVEL = 12  # the core's deepest octree (Body refuses deeper ones)


def level(text: str) -> int:
    """argparse type: an octree level, 0..12."""
    v = count(text)
    if v > MAX_LEVEL:
        raise argparse.ArgumentTypeError(f"an octree level is 0..{MAX_LEVEL}, got {text!r}")
    return v


def port(text: str) -> int:
    """argparse type: a TCP port, 0..65535 (0: any free port)."""
    v = count(text)
    if v > 65535:
        raise argparse.ArgumentTypeError(f"a port is 0..65535, got {text!r}")
    return v


class Parser(argparse.ArgumentParser):
    """argparse with octoflex's error surface: a bad argument is one line on stderr,
    ``octoflex: error: COMMAND: what was wrong (see 'octoflex COMMAND --help')``, exit
    status 2. Arguments declared ``type=int`` or ``type=float`` (the benches' too) take
    the checked :func:`count` (:func:`level` for ``--*level(s)``, :func:`at_least_one`
    for ``--*steps``, ``--*repeats``, ``--*rounds``, ``--*every``, ``--sizes``) and
    :func:`finite` instead: no command starts a run with a negative step count, a level the core
    refuses, or a NaN tolerance."""

    def add_argument(self, *args, **kwargs):
        names = [a.lstrip("-").replace("-", "_") for a in args]
        if kwargs.get("type") is int and any(n.endswith(("level", "levels")) for n in names):
            kwargs["type"] = level
        elif kwargs.get("type") is int and any(n.endswith(("steps", "repeats", "rounds", "every", "sizes")) for n in names):
            kwargs["type"] = at_least_one
        elif kwargs.get("type") is int:
            kwargs["type"] = count
        elif kwargs.get("type") is float:
            kwargs["type"] = finite
        return super().add_argument(*args, **kwargs)

    def error(self, message: str):
        command = self.prog.split(" ", 1)[1] if " " in self.prog else ""
        where = f"{command}: " if command else ""
        print(f"octoflex: error: {where}{message} (see '{self.prog} --help')", file=sys.stderr)
        raise SystemExit(EXIT_INPUT)


# ---------------------------------------------------------------- output paths

def _why_not_writable(d: Path) -> str | None:
    probe = d / f".octoflex-write-test-{os.getpid()}"
    try:
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        return e.strerror or str(e)
    return None


def output_dir(path: str | os.PathLike, option: str, for_file: Path | None = None) -> Path:
    """Creates the output directory ``path`` (with its parents) and checks that files can
    be written in it; raises ``InputError`` naming ``option`` and the fix otherwise
    (``for_file``: the directory is that file's, named in the message)."""
    p = Path(path)
    name = f"{option} {str(for_file if for_file is not None else p)!r}"
    fix = f"choose another {option} {'path' if for_file is not None else 'directory'}"
    for q in [p, *p.parents]:
        if q.exists() and not q.is_dir():
            raise InputError(f"{name}: {str(q)!r} is a file, not a directory: remove it or {fix}")
        if q.exists():
            break
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(f"{name}: cannot create the directory {str(p)!r} ({e.strerror or e}): {fix} in a place you can write") from None
    why = _why_not_writable(p)
    if why:
        raise InputError(f"{name}: cannot write files in {str(p)!r} ({why}): {fix} in a place you can write")
    return p


def output_file(path: str | os.PathLike, option: str, suffixes: tuple[str, ...] | None = None) -> Path:
    """Checks that the file ``path`` can be written (its directory is created): not a
    directory, an allowed suffix, a writable directory; raises ``InputError`` otherwise."""
    p = Path(path)
    if suffixes and p.suffix.lower() not in suffixes:
        raise InputError(f"{option} writes {' or '.join(suffixes)} files, got {str(p)!r}: end the name with {suffixes[0]}")
    if p.is_dir():
        example = p / ("out" + (suffixes or (".json",))[0])
        raise InputError(f"{option} {str(p)!r} is a directory: give a file name, such as {str(example)!r}")
    output_dir(p.parent, option, for_file=p)
    return p


# ---------------------------------------------------------------- Ctrl-C

class StopOnInterrupt:
    """While active (on the main thread), Ctrl-C (SIGINT) sets :attr:`requested` instead
    of raising: the run loop stops after the step in flight and writes what it has. A
    step runs in Rust with the GIL released, so Python sees the signal when it returns.
    A second Ctrl-C raises ``KeyboardInterrupt`` as usual."""

    def __init__(self, what: str = "the current step"):
        self.requested = False
        self.what = what
        self._previous = None

    def _handle(self, signum, frame) -> None:
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True
        print(f"\noctoflex: interrupted: stopping after {self.what} and writing the outputs (Ctrl-C again to stop at once)",
              file=sys.stderr, flush=True)

    def __enter__(self) -> "StopOnInterrupt":
        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGINT, self._handle)
        return self

    def __exit__(self, *exc) -> None:
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)
            self._previous = None


# ---------------------------------------------------------------- convergence

def static_failure(sim, error: ConvergenceError) -> dict:
    """The info of a static solve that stopped at its cap (``solve_static`` raises
    ``ConvergenceError`` and keeps the state it reached): the relative residual the
    solver reports in its message, else ``‖f − f_int(u)‖ / ‖f‖`` over the free DOFs."""
    import re

    m = re.search(r"relative residual ([-+0-9.eE]+|NaN|inf)", str(error))
    residual = float(m.group(1)) if m else None
    if residual is None and hasattr(sim, "residual_forces"):
        free = ~sim.fixed_mask()
        r = np.linalg.norm(sim.residual_forces()[free])
        f = np.linalg.norm(sim.external_force()[free])
        residual = float(r / f) if f > 0 else float(r)
    it = re.search(r"after (\d+) iterations", str(error))
    key = "newton_iterations" if str(error).startswith("Newton") else "iterations"
    return {key: int(it.group(1)) if it else None, "residual": residual, "converged": False, "message": str(error)}


def convergence_summary(steps: list[dict]) -> dict:
    """``{"steps", "not_converged", "worst_residual", "substepped", "rejected"}`` of per-step
    (or per-solve) infos: the worst residual is over the steps that did not converge (over
    all when all did); ``substepped`` counts the steps retried in substeps, ``rejected`` the
    attempts thrown away."""
    bad = [s for s in steps if not s.get("converged", True)]
    pool = [s.get("residual") for s in (bad or steps)]
    pool = [r for r in pool if r is not None and math.isfinite(r)]
    return {"steps": len(steps), "not_converged": len(bad), "worst_residual": max(pool) if pool else None,
            "substepped": sum(1 for s in steps if s.get("substeps", 1) > 1), "rejected": sum(s.get("rejected", 0) for s in steps)}


def convergence_warning(summary: dict, sim, static_message: str | None = None) -> str | None:
    """The line ``simulate`` prints when steps or a static solve stopped at a cap (None
    when every one converged)."""
    n, bad, worst = summary["steps"], summary["not_converged"], summary["worst_residual"]
    sub = summary.get("substepped", 0)
    note = (f"octoflex: note: {sub} of {n} steps were retried in substeps ({summary.get('rejected', 0)} attempts rejected: "
            "stopped at their cap above retry_residual, non-finite or inverted); a smaller dt avoids the retries") if sub else None
    if bad == 0:
        return note
    if note:
        return note + "\n" + convergence_warning(dict(summary, substepped=0), sim, static_message)
    if static_message is not None:
        return f"octoflex: warning: the static solve stopped at its cap; the outputs hold the state it reached: {static_message}"
    res = f"worst relative residual {worst:.2g}" if worst is not None else "residual unknown"
    cap = getattr(sim, "max_iterations", None)
    if float(getattr(sim, "tolerance", 1.0)) == 0.0:
        return (f"octoflex: note: [solver] tolerance = 0 (budget mode): every step ran its max_iterations = {cap} CG iterations "
                f"({res}); set a tolerance > 0 for steps that stop when they converge")
    return (f"octoflex: warning: {bad} of {n} steps stopped at max_iterations = {cap} ({res}); "
            "raise [solver] max_iterations or tolerance, or reduce dt")


# ---------------------------------------------------------------- errors

def describe_os_error(e: OSError) -> str:
    name = f" {e.filename!r}" if getattr(e, "filename", None) else ""
    return f"cannot use{name}: {e.strerror or e}; check the path and its permissions"


def run_command(func, args) -> int:
    """Runs a command with the error surface: exit status 2 and one line for a bad input
    (an ``InputError`` and the other refusals, a path that cannot be read or written, a
    missing optional package), 1 for a run that failed (diverged, did not converge in
    strict mode, an internal error), 130 for Ctrl-C."""
    try:
        return func(args)
    except KeyboardInterrupt:
        print("\noctoflex: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except (ConvergenceError, DivergenceError, InternalError) as e:
        print(f"octoflex: error: {e}", file=sys.stderr)
        return EXIT_FAILED
    except OctoflexError as e:
        print(f"octoflex: error: {e}", file=sys.stderr)
        return EXIT_INPUT
    except MemoryError as e:
        print(f"octoflex: error: out of memory ({e or 'allocation failed'}): lower max_level", file=sys.stderr)
        return EXIT_FAILED
    except BrokenPipeError:
        # `octoflex ... | head`: the reader left; say nothing more on a closed pipe.
        try:
            sys.stdout = open(os.devnull, "w")
        except OSError:
            pass
        return EXIT_FAILED
    except OSError as e:
        print(f"octoflex: error: {describe_os_error(e)}", file=sys.stderr)
        return EXIT_INPUT
    except ModuleNotFoundError as e:
        print(f"octoflex: error: this command needs the Python package {e.name!r}, which is not installed: "
              f"pip install {e.name} (make build installs every optional package)", file=sys.stderr)
        return EXIT_INPUT
