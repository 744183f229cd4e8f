"""Config files: every error names the file, the key and what was expected."""

import pytest

from nxtform.config import ConfigError, load_arena, load_fleet

ROBOT = (
    "{name: %s, marker_id: %d, marker_size_m: 0.08, marker_height_m: 0.12, brick: '%s', "
    "wheel_radius_m: 0.028, track_m: 0.12}"
)


def fleet_file(tmp_path, *robots):
    p = tmp_path / "fleet.yaml"
    p.write_text("robots:\n" + "".join(f"  - {r}\n" for r in robots))
    return p


def test_shipped_configs_load():
    fleet = load_fleet("configs/fleet.yaml")
    assert [r.name for r in fleet.robots][:2] == ["r1", "r2"]
    arena = load_arena("configs/arena.yaml")
    assert arena.size == (4.0, 3.0) and len(arena.reference_markers) == 6


def test_brick_kinds(tmp_path):
    p = fleet_file(tmp_path, ROBOT % ("a", 1, "00:16:53:0a:0b:0c"),
                   ROBOT % ("b", 2, "/dev/rfcomm1"), ROBOT % ("c", 3, "usb"),
                   ROBOT % ("d", 4, "mock:d"))
    kinds = [r.brick.kind for r in load_fleet(p).robots]
    assert kinds == ["bluetooth", "devfile", "usb", "mock"]


@pytest.mark.parametrize(
    ("robots", "message"),
    [
        ([ROBOT % ("a", 1, "mock:a"), ROBOT % ("a", 2, "mock:b")],
         r"robots\[1\]\.name: expected a value not used by another entry, got 'a'"),
        ([ROBOT % ("a", 1, "mock:a"), ROBOT % ("b", 1, "mock:b")],
         r"robots\[1\]\.marker_id: expected a value not used by another entry, got 1"),
        ([ROBOT % ("a", 1, "mock:a"), ROBOT % ("b", 2, "mock:a")],
         r"robots\[1\]\.brick: expected a value not used by another entry"),
        ([ROBOT % ("a", 1, "bluetooth-please")], r"robots\[0\]\.brick: expected a Bluetooth"),
        (["{name: a, marker_id: 1}"], r"robots\[0\]\.brick: expected this key"),
        ([ROBOT.replace("}", ", left_port: D}") % ("a", 1, "mock:a")],
         r"robots\[0\]\.left_port: expected one of A, B, C, got 'D'"),
        ([ROBOT.replace("}", ", colour: red}") % ("a", 1, "mock:a")],
         r"robots\[0\]\.colour: unknown key"),
        ([ROBOT.replace("track_m: 0.12", "track_m: wide") % ("a", 1, "mock:a")],
         r"robots\[0\]\.track_m: expected a number > 0 and <= 2, got 'wide'"),
    ],
)
def test_fleet_errors(tmp_path, robots, message):
    with pytest.raises(ConfigError, match=r"fleet\.yaml: " + message):
        load_fleet(fleet_file(tmp_path, *robots))


def test_missing_and_broken_files(tmp_path):
    with pytest.raises(ConfigError, match=r"nope\.yaml: file not found"):
        load_fleet(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("robots: [\n")
    with pytest.raises(ConfigError, match=r"bad\.yaml: not valid YAML at line"):
        load_fleet(bad)
    bad.write_text("- just\n- a list\n")
    with pytest.raises(ConfigError, match=r"bad\.yaml: <top level>: expected a mapping"):
        load_fleet(bad)


def test_arena_errors(tmp_path):
    p = tmp_path / "arena.yaml"
    p.write_text("bounds: {min: [0, 0], max: [0, 3]}\n")
    with pytest.raises(ConfigError, match=r"arena\.yaml: bounds\.max: expected both"):
        load_arena(p)
    p.write_text("bounds: {min: [0, 0], max: [4, 3]}\nobstacles: [{centre: [1, 1]}]\n")
    with pytest.raises(ConfigError, match=r"obstacles\[0\]\.radius_m: expected this key"):
        load_arena(p)


@pytest.mark.parametrize("content", [b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR\xff\xfe",
                                     "robots: [{name: r\xe9}]\n".encode("latin-1")])
def test_binary_or_non_utf8_file_is_one_clear_error(tmp_path, content):
    bad = tmp_path / "fleet.yaml"
    bad.write_bytes(content)
    with pytest.raises(ConfigError, match=r"fleet\.yaml: not a text file: expected YAML in "
                       r"UTF-8, byte \d+ is 0x[0-9a-f]{2}$"):
        load_fleet(bad)


def test_binary_fleet_via_the_cli_is_one_line_exit_2(tmp_path, capsys):
    from nxtform.cli import main

    bad = tmp_path / "fleet.yaml"
    bad.write_bytes(bytes(range(256)))
    code = main(["track", "--video", "x.mkv", "--fleet", str(bad)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    assert f"{bad}: not a text file" in err[0]


def test_marker_only_fleet_loads_for_tracking_but_not_for_driving(tmp_path):
    from nxtform.config import load_markers

    p = fleet_file(tmp_path, "{name: a, marker_id: 1, marker_size_m: 0.08, "
                   "marker_height_m: 0.12}")
    fleet = load_markers(p)
    assert fleet.names() == ["a"] and fleet.robots[0].marker_size_m == 0.08
    with pytest.raises(ConfigError, match=r"robots\[0\]\.brick: expected this key"):
        load_fleet(p)
    full = load_markers("configs/fleet.yaml")  # a full fleet file reads as markers too
    assert [r.marker_id for r in full.robots] == [1, 2, 3, 4, 5, 6]
    dup = fleet_file(tmp_path, "{name: a, marker_id: 1, marker_size_m: 0.08, "
                     "marker_height_m: 0.12}", "{name: b, marker_id: 1, marker_size_m: 0.08, "
                     "marker_height_m: 0.12}")
    with pytest.raises(ConfigError, match=r"robots\[1\]\.marker_id: expected a value not used"):
        load_markers(dup)


def test_a_long_wrong_value_is_shown_by_its_first_entries(tmp_path):
    """A wrong value is quoted whole when short and cut to its first entries when long: a
    mission given the formations file's whole mapping, or a fleet's robot as a long list."""
    from nxtform.control.formation import load_formations
    from nxtform.scenario.mission import load_mission

    with pytest.raises(ConfigError) as err:
        load_mission("configs/formations.yaml", load_formations("configs/formations.yaml"))
    line = str(err.value)
    assert line.startswith("configs/formations.yaml: formations: expected a list of formation "
                           "names, got {'box': ")
    assert line.endswith(", ...}") and len(line) < 300 and "\n" not in line
    p = fleet_file(tmp_path, "[" + ", ".join(str(i) for i in range(50)) + "]")
    with pytest.raises(ConfigError, match=r"robots\[0\]: expected a mapping, got \[0, 1, 2, 3, "
                       r"4, 5, \.\.\.\]$"):
        load_fleet(p)
