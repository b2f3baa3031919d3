"""Task markers in the viewer: each kind becomes scene geometry, and a policy's targets and box
show while it plays (and go with the Task markers toggle)."""
from __future__ import annotations

import mujoco
import numpy as np
import pytest

from core.tasks.markers import Marker
from studio_helpers import shown_view, studio, tiny_prior, tiny_run  # noqa: F401


def test_each_marker_kind_becomes_one_decor_geom():
    from viewers.markers import add_markers
    from viewers.offscreen import scene_model

    model = scene_model()
    scn = mujoco.MjvScene(model, maxgeom=10)
    markers = [Marker("sphere", (1.0, 0.0, 1.0), (0.2,), label="ball"),
               Marker("box", (0.0, 1.0, 0.2), (0.2, 0.3, 0.4), label="box"),
               Marker("arrow", (0.0, 0.0, 1.0), (0.5,), direction=(0.0, 3.0, 0.0)),
               Marker("disc", (2.0, 2.0, 0.01), (0.3,), label="target")]
    assert add_markers(scn, markers) == 4
    g = [scn.geoms[i] for i in range(4)]
    assert [int(x.type) for x in g] == [int(mujoco.mjtGeom.mjGEOM_SPHERE), int(mujoco.mjtGeom.mjGEOM_BOX),
                                        int(mujoco.mjtGeom.mjGEOM_ARROW), int(mujoco.mjtGeom.mjGEOM_CYLINDER)]
    np.testing.assert_allclose(g[0].pos, (1.0, 0.0, 1.0))
    np.testing.assert_allclose(g[1].size, (0.2, 0.3, 0.4))
    assert g[3].size[0] == pytest.approx(0.3) and g[3].size[2] < 0.01  # a flat disc
    # The arrow runs from its position along the direction, as long as its size says.
    z = np.asarray(g[2].mat).reshape(3, 3)[:, 2]
    np.testing.assert_allclose(z, (0.0, 1.0, 0.0), atol=1e-6)
    assert g[2].size[2] == pytest.approx(0.5)
    assert g[0].label == "ball" and g[3].label == "target"
    assert all(int(x.category) == int(mujoco.mjtCatBit.mjCAT_DECOR) for x in g)

    full = mujoco.MjvScene(model, maxgeom=2)
    assert add_markers(full, markers) == 2  # a full scene takes what fits, without error
    with pytest.raises(ValueError, match="'cone'.*sphere, box, arrow, disc"):
        add_markers(mujoco.MjvScene(model, maxgeom=4), [Marker("cone", (0, 0, 0), label="odd")])
    assert add_markers(mujoco.MjvScene(model, maxgeom=4), [Marker("arrow", (0, 0, 0), (0.5,), (0, 0, 0))]) == 0


@pytest.mark.gl
def test_marker_overlays_change_the_picture(qtbot):
    from viewers.markers import add_markers

    v = shown_view(qtbot)
    plain = v.grab_rgb()
    shown = {}
    for kind, m in {"sphere": Marker("sphere", (0.6, -0.6, 0.5), (0.2,), colour=(0.1, 0.9, 0.1, 1)),
                    "box": Marker("box", (0.6, -0.6, 0.2), (0.2, 0.2, 0.2), colour=(0.1, 0.9, 0.1, 1)),
                    "arrow": Marker("arrow", (0.0, 0.0, 1.2), (0.8,), (0.0, -1.0, 0.0), colour=(0.1, 0.9, 0.1, 1)),
                    "disc": Marker("disc", (0.6, -0.6, 0.01), (0.4,), colour=(0.1, 0.9, 0.1, 1))}.items():
        fn = (lambda m: lambda scn: add_markers(scn, [m]))(m)
        v.add_overlay(fn)
        img = v.grab_rgb()
        v.remove_overlay(fn)
        green = (img[..., 1].astype(int) - img[..., 0] > 80) & (img[..., 1].astype(int) - img[..., 2] > 80)
        shown[kind] = int(green.sum())
    assert all(n > 150 for n in shown.values()), f"green marker pixels per kind: {shown}"
    np.testing.assert_array_equal(v.grab_rgb(), plain)


@pytest.fixture(scope="module")
def carry_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("marker_runs")
    return tiny_run(root, tiny_prior(root), task="carry", name="carry",
                    task_config={"box_distance": [1.0, 1.2], "target_distance": [1.0, 1.2]})


@pytest.mark.gl
def test_a_carry_policy_shows_its_box_and_target(qtbot, studio, carry_run):
    w = studio
    with qtbot.waitExposed(w):
        w.show()
    assert w.play_checkpoint(str(carry_run / "checkpoints" / "iter_000002.safetensors"))
    assert {m.label for m in w.markers} == {"box", "target"}
    qtbot.waitUntil(lambda: w.policy.steps >= 3, timeout=20000)
    w.toggle_play()
    box = next(m for m in w.markers if m.label == "box")
    from core.tasks.carry import BOX

    np.testing.assert_allclose(box.position, w.policy.env.frame.obj_pos[BOX][0], atol=1e-9)  # the simulated box
    with_markers = w.view.grab_rgb()
    w.markers_action.trigger()  # M: off
    assert not w.markers_action.isChecked()
    without = w.view.grab_rgb()
    changed = (np.abs(with_markers.astype(int) - without.astype(int)).sum(axis=-1) > 40).mean()
    assert changed > 0.003, f"the box and target changed only {changed:.4f} of the picture"
    w.markers_action.trigger()
    np.testing.assert_array_equal(w.view.grab_rgb(), with_markers)
    w.stop_policy()
    assert w.markers == () and np.abs(w.view.grab_rgb().astype(int) - with_markers.astype(int)).mean() > 0.1
