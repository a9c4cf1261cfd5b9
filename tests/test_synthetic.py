"""SynthRoad: determinism, exact ground truth and the KITTI conventions (DESIGN.md, "Data")."""
import numpy as np
import pytest

from thesislib.data.frame import IGNORE_INDEX, SEMANTIC_CLASSES, Frame
from thesislib.data.synthetic import CAMERA_HEIGHT, FRAME_RATE, SKY_DEPTH, SynthRoad

VEHICLE, SKY, TREE, BUILDING, ROAD, SIGN = range(6)
ARRAYS = ("image", "semantic", "depth", "boxes", "labels", "track_ids", "distances", "occlusion",
          "truncation", "dimensions", "locations", "rotation_y", "alpha", "K")


@pytest.fixture(scope="module")
def road():
    return SynthRoad(seed=0)


@pytest.fixture(scope="module")
def frames(road):
    return [road.frame(i) for i in range(8)]


@pytest.fixture(scope="module")
def drive(road):
    return road.sequence(40)


def assert_same(f: Frame, g: Frame):
    assert f.index == g.index and f.camera_height == g.camera_height
    for name in ARRAYS:
        a, b = getattr(f, name), getattr(g, name)
        assert a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes(), name


def kitti_corners(dim, loc, ry):
    """[8, 3] corners of a KITTI 3-D box (the devkit's formula, written out)."""
    h, w, l = dim
    x = np.array([l, l, -l, -l, l, l, -l, -l]) / 2
    y = np.array([0, 0, 0, 0, -h, -h, -h, -h])
    z = np.array([w, -w, -w, w, w, -w, -w, w]) / 2
    R = np.array([[np.cos(ry), 0, np.sin(ry)], [0, 1, 0], [-np.sin(ry), 0, np.cos(ry)]])
    return (R @ np.stack([x, y, z])).T + loc


def ground_z(frame):
    v = np.arange(frame.image.shape[0], dtype=np.float64)
    with np.errstate(divide="ignore"):
        return frame.K[1, 1] * frame.camera_height / (v - frame.K[1, 2])  # [H]


def test_frame_contract(frames):
    H, W = 128, 416
    for f in frames:
        assert f.image.shape == (H, W, 3) and f.image.dtype == np.uint8
        assert f.semantic.shape == (H, W) and f.semantic.dtype == np.uint8
        assert f.depth.shape == (H, W) and f.depth.dtype == np.float32
        n = len(f)
        assert f.boxes.shape == (n, 4) and f.boxes.dtype == np.float32
        assert f.dimensions.shape == f.locations.shape == (n, 3)
        for name in ("labels", "track_ids"):
            assert getattr(f, name).shape == (n,) and getattr(f, name).dtype == np.int64
        assert set(np.unique(f.semantic)) <= set(range(len(SEMANTIC_CLASSES))) | {IGNORE_INDEX}
        assert np.all(f.depth[f.semantic == SKY] == SKY_DEPTH) and f.depth.max() <= SKY_DEPTH
        assert np.all((f.occlusion >= 0) & (f.occlusion <= 1) & (f.truncation >= 0) & (f.truncation <= 1))
    K = frames[0].K
    assert K[0, 0] == pytest.approx(721.5377 * W / 1242) and K[1, 2] == pytest.approx(172.854 * H / 375)
    assert frames[0].camera_height == CAMERA_HEIGHT == 1.65 and FRAME_RATE == 10.0


def test_determinism():
    a, b = SynthRoad(seed=3), SynthRoad(seed=3)
    assert_same(a.frame(5), b.frame(5))
    for f, g in zip(a.sequence(3), b.sequence(3)):
        assert_same(f, g)
    other = SynthRoad(seed=4).frame(5)
    assert a.frame(5).image.tobytes() != other.image.tobytes()
    assert a.frame(5).depth.tobytes() != other.depth.tobytes()
    assert a.frame(5).image.tobytes() != a.frame(6).image.tobytes()


def test_sequence_start_is_a_time_offset(road):
    for f, g in zip(road.sequence(3, start=4), road.sequence(7)[4:]):
        assert_same(f, g)
    assert [f.index for f in road.sequence(2, start=5)] == [5, 6]


def test_ground_plane_depth_is_exact(frames):
    errors = []
    for f in frames[:4]:
        rows, _ = np.nonzero(f.semantic == ROAD)
        z = ground_z(f)[rows]
        errors.append(np.abs(f.depth[f.semantic == ROAD] - z) / z)
    errors = np.concatenate(errors)
    assert len(errors) > 10_000
    assert np.median(errors) < 1e-6 and errors.max() < 1e-5


def test_all_classes_present(frames):
    seen = set().union(*(np.unique(f.semantic).tolist() for f in frames))
    assert set(range(len(SEMANTIC_CLASSES))) <= seen


def test_ignore_off_road_ground_is_outside_the_road(frames):
    """Ignore pixels on the ground plane (sidewalk, kerb, verge) lie left or right of each
    row's road pixels, never between them (lane markings are road)."""
    checked = 0
    for f in frames:
        on_ground = np.abs(f.depth - ground_z(f)[:, None]) <= 1e-5 * f.depth
        for v in range(f.image.shape[0]):
            road_cols = np.nonzero(f.semantic[v] == ROAD)[0]
            if len(road_cols) < 2:
                continue
            between = np.arange(road_cols[0], road_cols[-1] + 1)
            ignore_between = (f.semantic[v, between] == IGNORE_INDEX) & on_ground[v, between]
            assert not ignore_between.any(), (f.index, v)
            checked += 1
        assert np.any((f.semantic == IGNORE_INDEX) & on_ground)  # sidewalks exist
    assert checked > 100


def test_ignore_off_ground_only_sign_poles():
    """Without vehicles, trees and buildings, ignore pixels off the ground are sign poles:
    each has a traffic-sign pixel above it in its column."""
    road = SynthRoad(seed=1, max_vehicles=0, tree_density=0.0, building_density=0.0, sign_density=0.2)
    poles = 0
    for i in range(3):
        f = road.frame(i)
        on_ground = np.abs(f.depth - ground_z(f)[:, None]) <= 1e-5 * f.depth
        vs, us = np.nonzero((f.semantic == IGNORE_INDEX) & ~on_ground)
        for v, u in zip(vs, us):
            assert np.any(f.semantic[:v, u] == SIGN), (i, v, u)
        poles += len(vs)
    assert poles > 20


def test_boxes_are_projected_3d_boxes(frames, drive):
    checked = 0
    for f in frames + drive[::5]:
        H, W = f.semantic.shape
        np.testing.assert_array_equal(f.distances, f.locations[:, 2])
        np.testing.assert_allclose(f.locations[:, 1], f.camera_height, atol=1e-6)
        alpha = np.angle(np.exp(1j * (f.rotation_y - np.arctan2(f.locations[:, 0], f.locations[:, 2]))))
        np.testing.assert_allclose(f.alpha, alpha, atol=1e-5)
        for box, dim, loc, ry in zip(f.boxes, f.dimensions, f.locations, f.rotation_y):
            c = kitti_corners(dim, loc, ry)
            if c[:, 2].min() <= 0.1:
                continue  # crosses the near plane: checked by the containment test below
            uv = (f.K @ c.T).T
            uv = uv[:, :2] / uv[:, 2:]
            expect = np.clip([*uv.min(0), *uv.max(0)], 0, [W - 1, H - 1, W - 1, H - 1])
            np.testing.assert_allclose(box, expect, atol=2e-3)
            checked += 1
    assert checked > 20


def test_vehicle_pixels_inside_boxes_and_3d_extent(frames, drive):
    for f in frames + drive[::5]:
        vs, us = np.nonzero(f.semantic == VEHICLE)
        assert len(vs) == 0 or len(f) > 0
        inside = ((f.boxes[:, 0] - 0.5 <= us[:, None]) & (us[:, None] <= f.boxes[:, 2] + 0.5)
                  & (f.boxes[:, 1] - 0.5 <= vs[:, None]) & (vs[:, None] <= f.boxes[:, 3] + 0.5))  # [P, N]
        assert inside.any(axis=1).all(), f.index
        corners = [kitti_corners(d, loc, r) for d, loc, r in zip(f.dimensions, f.locations, f.rotation_y)]
        z_range = np.array([[c[:, 2].min(), c[:, 2].max()] for c in corners]).reshape(-1, 2)
        z = f.depth[vs, us][:, None]
        in_extent = inside & (z >= z_range[:, 0] - 1e-3) & (z <= z_range[:, 1] + 1e-3)
        assert in_extent.any(axis=1).all(), f.index


def test_occlusion_truncation_and_traffic_flow(drive):
    assert max(f.occlusion.max(initial=0) for f in drive) > 0.3
    assert max(f.truncation.max(initial=0) for f in drive) > 0
    first, last = set(drive[0].track_ids.tolist()), set(drive[-1].track_ids.tolist())
    assert last - first and first - last  # vehicles entered and left the view
    ry = np.concatenate([f.rotation_y for f in drive])
    assert np.any(np.abs(ry + np.pi / 2) < 0.3)  # driving away, KITTI rotation_y = -pi/2
    assert np.any(np.abs(ry - np.pi / 2) < 0.3)  # oncoming, rotation_y = +pi/2
    assert set(np.concatenate([f.labels for f in drive]).tolist()) <= {0, 1, 2}
    approaching = 0  # rotation_y = +pi/2 means facing the camera: such tracks come closer
    for f, g in zip(drive, drive[1:]):
        for tid, ry, z in zip(f.track_ids, f.rotation_y, f.distances):
            if abs(ry - np.pi / 2) < 0.3 and tid in g.track_ids:
                assert g.distances[g.track_ids == tid][0] < z - 0.3, tid
                approaching += 1
    assert approaching > 5
    for f in drive:  # one box per track per frame
        assert len(set(f.track_ids.tolist())) == len(f)


def test_vehicle_dimensions_are_kitti_like(frames, drive):
    dims = np.concatenate([f.dimensions for f in frames + drive])
    labels = np.concatenate([f.labels for f in frames + drive])
    cars = dims[labels == 0]
    assert len(cars) > 10
    np.testing.assert_allclose(np.median(cars, axis=0), [1.53, 1.63, 3.88], rtol=0.08)
    assert np.all(dims[labels == 2][:, 2] > 7) if np.any(labels == 2) else True


def test_appearance_varies(frames):
    brightness = [f.image.mean() for f in frames]
    sky = np.array([f.image[f.semantic == SKY].mean(axis=0) for f in frames])  # [F, 3]
    assert np.std(brightness) > 3.0
    assert sky.std(axis=0).max() > 8.0
    assert all(f.image.std() > 20 for f in frames)  # textured, not flat


def test_bad_options():
    with pytest.raises(TypeError, match="lanes_count"):
        SynthRoad(lanes_count=3)
    with pytest.raises(ValueError, match="size"):
        SynthRoad(size=(0, 416))
    with pytest.raises(ValueError, match="size"):
        SynthRoad(size=(128, -4))
    with pytest.raises(ValueError, match="blur"):
        SynthRoad(blur=(2.0, 1.0))
    with pytest.raises(ValueError, match="num_lanes"):
        SynthRoad(num_lanes=0)
