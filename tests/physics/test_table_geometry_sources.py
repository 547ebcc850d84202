"""The table's geometry is written once, in ttdrake/physics/table.py: models/table.sdf (the
robot model's collision scene and the plant's Meshcat scene) and the camera scene
(systems/camera_sim.add_table_scene) must agree with it."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pytest

from ttdrake.models import model_path
from ttdrake.physics.table import (
    NET_HEIGHT,
    NET_OVERHANG,
    NET_X,
    TABLE_HEIGHT,
    TABLE_LENGTH,
    TABLE_THICKNESS,
    TABLE_WIDTH,
)


def _box(link: ET.Element, kind: str, name: str) -> tuple[np.ndarray, np.ndarray]:
    """(centre xyz, size xyz) of the named box visual or collision of ``link`` (m)."""
    for element in link.iter(kind):
        if element.get("name") == name:
            pose = np.array([float(v) for v in element.find("pose").text.split()])
            np.testing.assert_allclose(pose[3:], 0.0, atol=0)  # axis-aligned in T
            size = element.find("geometry/box/size").text.split()
            return pose[:3], np.array([float(v) for v in size])
    raise AssertionError(f"no {kind} named {name!r}")


@pytest.mark.parametrize("kind", ["visual", "collision"])
def test_table_sdf_top_net_and_floor_are_physics_table(kind):
    root = ET.parse(model_path("table.sdf")).getroot()
    links = {link.get("name"): link for link in root.iter("link")}
    centre, size = _box(links["table"], kind, "top")
    np.testing.assert_allclose(size, [TABLE_LENGTH, TABLE_WIDTH, TABLE_THICKNESS], atol=1e-12)
    # the playing surface at z_T = 0, the robot's end line at x_T = 0
    np.testing.assert_allclose(
        centre + 0.5 * size, [TABLE_LENGTH, TABLE_WIDTH / 2, 0.0], atol=1e-12
    )
    np.testing.assert_allclose(centre - 0.5 * size, [0.0, -TABLE_WIDTH / 2, -TABLE_THICKNESS])
    centre, size = _box(links["table"], kind, "net")
    assert centre[0] == pytest.approx(NET_X, abs=1e-12) and centre[1] == 0.0
    assert centre[2] - size[2] / 2 == pytest.approx(0.0, abs=1e-12)
    assert centre[2] + size[2] / 2 == pytest.approx(NET_HEIGHT, abs=1e-12)
    assert size[1] == pytest.approx(TABLE_WIDTH + 2 * NET_OVERHANG, abs=1e-12)
    centre, size = _box(links["floor"], kind, "floor")
    assert centre[2] + size[2] / 2 == pytest.approx(-TABLE_HEIGHT, abs=1e-12)


def test_camera_scene_table_is_physics_table():
    """The rendered scene's table top and net, read back from its SceneGraph."""
    from pydrake.geometry import Box, SceneGraph

    from ttdrake.systems.camera_sim import add_table_scene

    sg = SceneGraph()
    add_table_scene(sg, sg.RegisterSource("test"))
    inspector = sg.model_inspector()
    boxes = {}
    for gid in inspector.GetAllGeometryIds():
        shape = inspector.GetShape(gid)
        assert isinstance(shape, Box)
        X = inspector.GetPoseInFrame(gid)
        assert np.allclose(X.rotation().matrix(), np.eye(3))
        boxes[inspector.GetName(gid)] = (
            X.translation(),
            np.array([shape.width(), shape.depth(), shape.height()]),
        )
    names = {n.split("::")[-1]: n for n in boxes}
    centre, size = boxes[names["table_top"]]
    np.testing.assert_allclose(
        centre + 0.5 * size, [TABLE_LENGTH, TABLE_WIDTH / 2, 0.0], atol=1e-12
    )
    np.testing.assert_allclose(size, [TABLE_LENGTH, TABLE_WIDTH, TABLE_THICKNESS], atol=1e-12)
    centre, size = boxes[names["net"]]
    assert centre[0] == pytest.approx(NET_X) and centre[2] + size[2] / 2 == pytest.approx(
        NET_HEIGHT
    )
    assert size[1] == pytest.approx(TABLE_WIDTH + 2 * NET_OVERHANG)
    centre, size = boxes[names["floor"]]
    assert centre[2] + size[2] / 2 == pytest.approx(-TABLE_HEIGHT, abs=1e-12)
