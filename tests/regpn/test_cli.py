"""The ``regpn`` command line's exits: Ctrl-C is 130 + one line, errors are one line, nothing wraps."""
from __future__ import annotations

import pytest

import regpn.cli as cli


def _run(argv, capsys) -> tuple[int, str]:
    with pytest.raises(SystemExit) as ex:
        cli.main(argv)
    return ex.value.code, capsys.readouterr().err


def _interrupt(*args, **kwargs):
    raise KeyboardInterrupt


def test_ctrl_c_inside_a_command(monkeypatch, capsys, tmp_path):
    monkeypatch.setattr(cli, "_read_points", _interrupt)  # the first thing `predict` does
    code, err = _run(["predict", str(tmp_path / "cloud.npy")], capsys)
    assert (code, err) == (130, "error: interrupted\n")


def test_ctrl_c_outside_a_command(monkeypatch, capsys):
    monkeypatch.setattr(cli, "app", _interrupt)
    code, err = _run(["predict", "x.npy"], capsys)
    assert (code, err) == (130, "error: interrupted\n")


def test_errors_are_one_unwrapped_line(monkeypatch, capsys):
    monkeypatch.setenv("COLUMNS", "40")
    name = "no_such_recipe_" + "x" * 150 + "[bold]"  # long, and with what rich would read as markup
    code, err = _run(["ship", "--recipe", name], capsys)
    assert code == 2 and err.count("\n") == 1 and err.startswith("error: unknown recipe") and name in err
