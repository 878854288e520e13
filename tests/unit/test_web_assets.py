"""The shipped hull mesh is the hull the ice and radar maths use."""

import numpy as np
import trimesh

from dpstation.model.hull import HullGeometry, mesh
from tests.conftest import ROOT


def test_hull_glb_matches_the_geometry():
    shipped = trimesh.load(ROOT / "web_assets" / "hull.glb", force="mesh")
    built = mesh(HullGeometry())
    np.testing.assert_allclose(shipped.bounds, built.bounds, atol=1e-5)
    assert np.isclose(shipped.volume, built.volume, rtol=1e-6)  # glTF stores float32
