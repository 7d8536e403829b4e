"""Town and route generation: determinism, the named routes' targets, waypoint spacing; the texture cache."""

import json

import numpy as np
import pytest

from worlds.catalog import is_training_town, load_town, town_seed
from worlds.generate import generate_town, turn_labels
from worlds.geometry import wrap_angle
from worlds.routes import load_route, route_names


def test_same_seed_same_town():
    a, b = generate_town("seed7", 7), generate_town("seed7", 7)
    assert len(a.lanes) == len(b.lanes)
    assert all(np.array_equal(x.points, y.points) for x, y in zip(a.lanes, b.lanes))
    assert [(q.x, q.y, q.height) for q in a.buildings] == [(q.x, q.y, q.height) for q in b.buildings]


def test_different_seeds_differ():
    a, b = generate_town("seed7", 7), generate_town("seed8", 8)
    assert len(a.buildings) != len(b.buildings) or a.bounds != b.bounds


def test_town_has_both_junction_kinds_and_props():
    t = load_town("town1")
    kinds = {j.kind for j in t.junctions}
    assert kinds == {"signal", "stop"}
    assert len(t.lights) > 0 and len(t.stop_signs) > 0
    assert len(t.buildings) > 50
    assert {p.kind for p in t.props} >= {"tree", "lamp"}
    degrees = {len(j.incoming) for j in t.junctions}
    assert degrees <= {3, 4} and 3 in degrees and 4 in degrees  # T and 4-way junctions


def test_headline_route_targets():
    r = load_route("town1/route0")
    assert 1000 <= r.length_m <= 1300
    assert r.junctions >= 6
    assert r.turns >= 2
    steps = np.linalg.norm(np.diff(r.waypoints, axis=0), axis=1)
    assert np.allclose(steps[:-1], 1.0, atol=1e-3)  # 1 m of arc length: chords a hair shorter in curves


def test_smoke_route_targets():
    r = load_route("town1/smoke")
    assert r.length_m <= 250 and r.junctions >= 1


def test_route_lanes_connect():
    t = load_town("town1")
    for name in route_names("town1"):
        r = load_route(name)
        for a, b in zip(r.lanes[:-1], r.lanes[1:]):
            assert b in t.lanes[a].successors


def test_names():
    assert town_seed("seed12") == 12
    assert not is_training_town("town1") and is_training_town("town2") and not is_training_town("seed1000")
    with pytest.raises(ValueError, match="valid"):
        town_seed("town9")
    with pytest.raises(ValueError, match="valid"):
        load_route("town1/route99")


def test_turn_labels():
    assert turn_labels([1.55, 0.02, -1.57]) == ["left", "straight", "right"]
    assert turn_labels([-1.57]) == ["right"]


def test_trimming_a_road_at_a_vertex_keeps_the_lane_ends_on_the_road():
    """seed17's north road reaches 12 m (the junction radius) at one of its vertices, up to float rounding
    (arc length 12.000000000000014): trimming once kept that vertex as well as the cut point, and the zero-length
    heading there put the lane's end point on the road's centre, so both lanes met and the straight-on connector
    jogged into the opposite lane."""
    from worlds.generate import JUNCTION_RADIUS, LANE_WIDTH, _trim
    from worlds.geometry import offset

    for road in load_town("seed17").roads:
        inner = _trim(road.centre, JUNCTION_RADIUS, JUNCTION_RADIUS)
        assert np.linalg.norm(np.diff(inner, axis=0), axis=1).min() > 1e-3, road.id
        lane = offset(inner, -LANE_WIDTH / 2)
        assert np.allclose(np.linalg.norm(lane - inner, axis=1), LANE_WIDTH / 2), road.id  # both ends in the lane too


@pytest.mark.parametrize("name", ["seed1", "seed5", "seed7", "seed17"])
def test_every_lane_is_continuous_and_every_connector_turns_square(name):
    """The towns that had the doubled vertex: no lane jumps at an end, and every connector goes straight on
    or turns a right angle (a road grid has no other way through a junction)."""
    town = load_town(name)
    for lane in town.lanes:
        assert np.linalg.norm(np.diff(lane.points, axis=0), axis=1).max() < 0.6, lane.id
        if lane.in_junction:
            turn = abs(float(wrap_angle(lane.heading[-1] - lane.heading[0])))
            assert turn < 0.05 or abs(turn - np.pi / 2) < 0.1, (lane.id, turn)


@pytest.mark.parametrize("name", ["seed1", "seed17"])
def test_no_approach_has_two_connectors_with_one_command(name):
    """Every approach's connectors carry distinct commands, and none doubles back."""
    town = load_town(name)
    for j in town.junctions:
        for li in j.incoming:
            turns = [town.lanes[c].turn for c in town.lanes[li].successors]
            assert len(turns) == len(set(turns)), (j.id, li, turns)
            for c in town.lanes[li].successors:
                lane = town.lanes[c]
                assert abs(float(wrap_angle(lane.heading[-1] - lane.heading[0]))) <= 2.6  # no doubling back


@pytest.mark.parametrize("name", ["seed1", "seed5", "seed17"])
def test_no_sign_post_or_light_mast_stands_on_a_lane(name):
    """Every post keeps 2.5 m from every lane centre line (the expert once hit a mast 0.3 m from seed17/route0's
    straight connector, when a doubled vertex made that connector jog)."""
    town = load_town(name)
    pts = np.concatenate([lane.points for lane in town.lanes])
    posts = [p for p in town.props if p.kind in ("sign", "mast")]
    assert posts and min(float(np.min(np.hypot(pts[:, 0] - p.x, pts[:, 1] - p.y))) for p in posts) >= 2.5


@pytest.fixture
def tiny_textures(tmp_path, monkeypatch):
    """A cache folder of its own (AD2_CACHE) holding small stand-in textures, so each rebuild is instant."""
    from worlds import scene

    rng = np.random.default_rng(0)
    images = {scene.GROUND: rng.integers(0, 256, (24, 40, 3), dtype=np.uint8), scene.ATLAS: rng.integers(0, 256, (8, 8, 3), dtype=np.uint8)}
    monkeypatch.setenv("AD2_CACHE", str(tmp_path))
    monkeypatch.setattr(scene, "fresh_textures", lambda town: {k: v.copy() for k, v in images.items()})
    monkeypatch.setattr(scene, "ground_shape", lambda town: images[scene.GROUND].shape)
    monkeypatch.setattr(scene, "ATLAS_SHAPE", images[scene.ATLAS].shape)
    monkeypatch.setattr(scene, "_CHECKED", {})
    return scene


def resize(path, size=(10, 6)):
    import cv2

    cv2.imwrite(str(path), cv2.resize(cv2.imread(str(path)), size))


def repaint(path):
    import cv2

    im = cv2.imread(str(path))
    im[0, 0] ^= 255
    cv2.imwrite(str(path), im)


@pytest.mark.parametrize(
    "damage, reason",
    [
        (lambda f: resize(f / "ground.png"), "ground.png is not the file digest.json recorded"),
        (lambda f: (f / "ground.png").write_bytes((f / "ground.png").read_bytes()[:200]), "ground.png is not the file digest.json recorded"),
        (lambda f: repaint(f / "atlas.png"), "atlas.png is not the file digest.json recorded"),
        (lambda f: (f / "atlas.png").unlink(), "atlas.png is missing"),
        (lambda f: (f / "digest.json").unlink(), "it has no digest.json (it was made before caches were checked)"),
        (lambda f: (f / "digest.json").write_text("{"), "its digest.json cannot be read"),
        (lambda f: (f / "digest.json").write_text("{}"), "its digest.json records no digests of ground.png"),
    ],
)
def test_a_damaged_texture_cache_is_rebuilt_with_one_line(tiny_textures, town1, capsys, damage, reason):
    scene = tiny_textures
    first = scene.texture_cache(town1)
    assert capsys.readouterr().err == ""  # a first build is silent
    files = {p.name: p.read_bytes() for p in first.folder.iterdir() if not p.name.startswith(".")}
    damage(first.folder)
    again = scene.texture_cache(town1)
    err = capsys.readouterr().err
    assert err.startswith(f"rebuilt the texture cache at {first.folder}: {reason}") and err.count("\n") == 1, err
    assert {p.name: p.read_bytes() for p in first.folder.iterdir() if not p.name.startswith(".")} == files
    assert again.digest == first.digest and np.array_equal(again.ground, first.ground)
    scene._CHECKED.clear()  # a new process: the rebuilt cache passes its checks as it is
    assert scene.texture_cache(town1).digest == first.digest and capsys.readouterr().err == ""


def test_a_wrong_size_texture_with_a_matching_digest_file_is_rebuilt(tiny_textures, town1, capsys):
    """The decoded shape is checked too: a digest file rewritten for a resized image does not vouch for it."""
    scene = tiny_textures
    folder = scene.texture_cache(town1).folder
    resize(folder / "ground.png")
    recorded = json.loads((folder / "digest.json").read_text())
    recorded["ground.png"]["file"] = scene.file_sha256(folder / "ground.png")
    (folder / "digest.json").write_text(json.dumps(recorded))
    scene.texture_cache(town1)
    assert capsys.readouterr().err.endswith("ground.png does not decode to the town's 40 x 24 px\n")


def test_the_texture_digest_is_of_the_pixels_and_names_the_town(tiny_textures, town1, monkeypatch):
    scene = tiny_textures
    digest = scene.texture_cache_digest("town1")
    assert digest == scene.texture_cache_digest(town1) and len(digest) == 64
    monkeypatch.setattr(scene, "_CHECKED", {})
    (scene.cache_folder(town1) / "digest.json").unlink()
    original = scene.fresh_textures
    monkeypatch.setattr(scene, "fresh_textures", lambda town: {k: v ^ 1 for k, v in original(town).items()})
    assert scene.texture_cache_digest("town1") != digest  # other pixels, another digest


def test_a_rebuilt_town_cache_is_byte_identical_to_a_fresh_build(tmp_path, monkeypatch, town1, capsys):
    """The real town1 textures: a copy of the machine's cache (built fresh where there is none, as any scene of town1
    would) with its ground cut to another size is rebuilt to the same files, digest and pixels."""
    from worlds import scene

    fresh = scene.texture_cache(town1)
    files = {name: (fresh.folder / name).read_bytes() for name in (scene.GROUND, scene.ATLAS, scene.DIGEST_FILE)}
    monkeypatch.setenv("AD2_CACHE", str(tmp_path))
    monkeypatch.setattr(scene, "_CHECKED", {})
    folder = scene.cache_folder(town1)
    folder.mkdir(parents=True)
    for name, data in files.items():
        (folder / name).write_bytes(data)
    resize(folder / scene.GROUND, (400, 300))
    capsys.readouterr()
    rebuilt = scene.texture_cache(town1)
    assert capsys.readouterr().err.startswith(f"rebuilt the texture cache at {folder}: ground.png is not the file")
    assert {name: (folder / name).read_bytes() for name in files} == files
    assert rebuilt.digest == fresh.digest and np.array_equal(rebuilt.ground, fresh.ground)
    assert rebuilt.ground.shape == scene.ground_shape(town1) and not rebuilt.ground.flags.writeable


def test_the_routes_cli_prefixes_its_error_with_its_name(capsys):
    from worlds.routes import PROG, main

    assert main(["nope"]) == 2
    assert capsys.readouterr().err == f"{PROG}: error: unknown town 'nope'; valid: town1, town2, town3, seedN (N a non-negative integer)\n"
