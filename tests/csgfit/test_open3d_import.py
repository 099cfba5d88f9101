"""csgfit imports open3d without its plotly / dash viewer, and that viewer still works when asked for."""
from __future__ import annotations

import subprocess
import sys
import textwrap


def _run(code: str, env_extra: dict | None = None) -> str:
    import os

    env = {k: v for k, v in os.environ.items() if k != "CSGFIT_EAGER_OPEN3D"}
    env.update(env_extra or {})
    out = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True, env=env,
                         timeout=300)
    assert out.returncode == 0, out.stderr
    return out.stdout.strip()


def test_import_csgfit_leaves_open3d_alone():
    """A host program that imports csgfit (and its API) gets open3d exactly as open3d ships it."""
    out = _run("""
        import sys
        import csgfit, csgfit.api, csgfit.cli
        print("open3d.visualization.draw_plotly" in sys.modules)
        import open3d
        print(getattr(sys.modules["open3d.visualization.draw_plotly"], "__csgfit_stand_in__", False))
    """)
    assert out.splitlines() == ["False", "False"]


def test_the_program_imports_open3d_without_dash_and_the_viewer_loads_on_use():
    out = _run("""
        import sys
        sys.argv[0] = "csgfit"  # as the console script
        import csgfit.cli, open3d
        import numpy as np
        print("dash" in sys.modules, "plotly" in sys.modules)
        cloud = open3d.geometry.PointCloud(open3d.utility.Vector3dVector(np.random.default_rng(0).random((20, 3))))
        fig = open3d.visualization.get_plotly_fig([cloud])  # the stand-in hands over to the real module
        from open3d.visualization import draw_plotly
        print(type(fig).__name__, "dash" in sys.modules, getattr(draw_plotly, "__csgfit_stand_in__", False))
    """)
    assert out.splitlines() == ["False False", "Figure True False"]


def test_stand_in_is_skipped_when_open3d_came_first_or_is_asked_for():
    assert _run("""
        import sys
        sys.argv[0] = "csgfit"
        import open3d, csgfit.cli
        print(getattr(sys.modules["open3d.visualization.draw_plotly"], "__csgfit_stand_in__", False))
    """) == "False"
    assert _run("""
        import sys
        sys.argv[0] = "csgfit"
        import csgfit.cli, open3d
        print("dash" in sys.modules)
    """, {"CSGFIT_EAGER_OPEN3D": "1"}) == "True"
