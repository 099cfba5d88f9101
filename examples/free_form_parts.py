"""Fit the two free-form examples (a hex nut, a 5-point star knob) and write the README's pictures and tree.json
excerpts.

    .venv/bin/python examples/free_form_parts.py [out_dir]

For each of examples/hex_nut.ply and examples/star_knob.ply: the fit with the default pipeline (seed 0, 2 threads),
``OUT/NAME.tree.json``, the picture docs/images/NAME_fit.png (the same drawing as ``csgfit --png``) and, printed,
the tree's expression and the body leaf as tree.json stores it (parameters, dimensions, description).
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import csgfit
from csgfit.report.render import render_fit

HERE = Path(__file__).resolve().parent
IMAGES = HERE.parent / "docs" / "images"
PARTS = ("hex_nut", "star_knob")


def main() -> None:
    out = Path(sys.argv[1]) if len(sys.argv) > 1 else Path("out")
    out.mkdir(parents=True, exist_ok=True)
    for name in PARTS:
        scan = HERE / f"{name}.ply"
        fit = csgfit.fit_primitives(scan, pipeline="default", seed=0, threads=2)
        fit.save(out / f"{name}.tree.json")
        render_fit(csgfit.exchange.io.read_cloud(scan).points, fit.to_mesh(), IMAGES / f"{name}_fit.png", title=scan.name)
        doc = json.loads((out / f"{name}.tree.json").read_text())
        body = next(leaf for leaf in _leaves(doc["tree"]) if leaf.get("name") == "body")
        print(f"{name}: {fit.tree.n_primitives} primitives, {fit.tree.expression()}, verdict "
              f"{fit.metrics['verdict']}, cd {fit.metrics['cd']:.4f}; m from {fit.metrics['body']}")
        params = {k: round(v, 2) for k, v in body["params"].items()}
        print(json.dumps({"type": body["type"], "name": body["name"], "description": body["description"],
                          "params": params}))


def _leaves(node: dict):
    """The leaves of a tree.json tree, left to right."""
    if "children" not in node:
        yield node
        return
    for child in node["children"]:
        yield from _leaves(child)


if __name__ == "__main__":
    main()
