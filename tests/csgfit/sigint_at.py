"""Run the ``csgfit`` console entry (``csgfit.cli:main``) and send the process a SIGINT from inside itself at one
chosen moment, so that a test of Ctrl-C handling never depends on timing.

    python sigint_at.py MOMENT REPORT CSGFIT_ARGS...

MOMENT is one of

    import:NAME          module NAME starts importing (its ``import`` audit event)
    native:NAME          the first Python call made while extension module NAME initialises
    call:MODULE:FUNC     function FUNC of MODULE is entered (wrapped as soon as MODULE has been imported)
    return:MODULE:FUNC   ... has returned
    stage:SECTION        the stage function of pipeline section SECTION is entered (the first Python call
                         after ``fit_primitives`` announces the stage to its ``progress`` callback)
    rename:N             the N-th output is about to be moved into place (``os.rename`` audit event onto a
                         visible file in the folder of ``-o``)
    exit                 ``main()`` has returned, before the interpreter finishes
    atexit               the interpreter is finishing (an atexit callback)
    never                no signal (control run)

The signal is ``os.kill(os.getpid(), SIGINT)``; MOMENT is written to REPORT just before it is sent, so a
test can tell that the moment happened. ``sys.argv`` is ``["csgfit", *CSGFIT_ARGS]``, as under the console
script.
"""
from __future__ import annotations

import _imp
import atexit
import importlib.util
import os
import signal
import sys

_FIRED: list[str] = []


def _fire(moment: str, report: str) -> None:
    if _FIRED:
        return
    _FIRED.append(moment)
    with open(report, "a", encoding="utf-8") as handle:
        handle.write(moment)
    os.kill(os.getpid(), signal.SIGINT)


class _AfterImport:
    """``sys.meta_path`` entry that calls ``hook(module)`` once module ``name`` has been executed."""

    def __init__(self, name: str, hook) -> None:
        self.name, self.hook = name, hook

    def find_spec(self, fullname, path=None, target=None):
        if fullname != self.name:
            return None
        sys.meta_path.remove(self)
        spec = importlib.util.find_spec(fullname)
        exec_module, hook = spec.loader.exec_module, self.hook

        def exec_then_hook(module):
            exec_module(module)
            hook(module)
        spec.loader.exec_module = exec_then_hook
        return spec


def _after_import(name: str, hook) -> None:
    if name in sys.modules:
        hook(sys.modules[name])
    else:
        sys.meta_path.insert(0, _AfterImport(name, hook))


def _wrap(fn, before, after):
    def wrapped(*args, **kwargs):
        if before is not None:
            before()
        result = fn(*args, **kwargs)
        if after is not None:
            after()
        return result
    return wrapped


def _arm(moment: str, report: str, out_dir: str) -> None:
    kind, _, what = moment.partition(":")
    fire = lambda: _fire(moment, report)  # noqa: E731

    if kind == "import":
        def on_import(event, args):
            if event == "import" and args[0] == what:
                fire()
        sys.addaudithook(on_import)
    elif kind == "native":
        native_init = (_imp.create_dynamic, _imp.exec_dynamic)
        depth = [0]

        def profile(frame, event, arg):
            if event == "c_call" and any(arg is f for f in native_init):
                depth[0] += 1
            elif event in ("c_return", "c_exception") and any(arg is f for f in native_init):
                depth[0] -= 1
            elif event == "call" and depth[0] > 0:
                sys.setprofile(None)
                fire()

        def on_import(event, args):
            if event == "import" and args[0] == what and not _FIRED:
                sys.setprofile(profile)
        sys.addaudithook(on_import)
    elif kind in ("call", "return"):
        module_name, _, func = what.partition(":")

        def patch(module):
            before, after = (fire, None) if kind == "call" else (None, fire)
            setattr(module, func, _wrap(getattr(module, func), before, after))
        _after_import(module_name, patch)
    elif kind == "stage":
        def first_call(frame, event, arg):
            if event == "call":  # the stage function itself
                sys.setprofile(None)
                fire()

        def patch_api(module):
            fit_primitives = module.fit_primitives

            def watched(*args, progress=None, **kwargs):
                def announce(section, key, index, total, seconds):
                    if progress is not None:
                        progress(section, key, index, total, seconds)
                    if section == what and seconds is None:  # about to start: arm for its first call
                        sys.setprofile(first_call)
                return fit_primitives(*args, progress=announce, **kwargs)
            module.fit_primitives = watched
        _after_import("csgfit.api", patch_api)
    elif kind == "rename":
        seen = [0]
        folder = os.path.realpath(out_dir)

        def on_rename(event, args):
            if event == "os.rename":
                dst = os.path.realpath(os.fsdecode(args[1]))
                if os.path.dirname(dst) == folder and not os.path.basename(dst).startswith("."):
                    seen[0] += 1
                    if seen[0] == int(what):
                        fire()
        sys.addaudithook(on_rename)
    elif kind == "atexit":
        atexit.register(fire)
    elif kind not in ("exit", "never"):
        raise SystemExit(f"unknown moment {moment!r}")


def _run() -> None:
    # A program started from a terminal has Python's SIGINT handler; one started in the background by a
    # non-interactive shell (a CI job, `make test &`, nohup) inherits SIGINT *ignored*, and csgfit then rightly
    # leaves it ignored. The cases here are about a user's Ctrl-C, so start as the terminal would.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    moment, report, *args = sys.argv[1:]
    if sys.path and os.path.abspath(sys.path[0] or ".") == os.path.dirname(os.path.abspath(__file__)):
        del sys.path[0]  # this folder holds tests, not modules
    out_dir = os.path.dirname(os.path.abspath(args[args.index("-o") + 1])) if "-o" in args else os.getcwd()
    _arm(moment, report, out_dir)
    sys.argv = ["csgfit", *args]
    from csgfit.cli import main

    code = main()
    if moment == "exit":
        _fire(moment, report)
    sys.exit(code)


if __name__ == "__main__":
    _run()
