"""[landmarks] registry: the site's table of installed codes, on by default when it exists."""

import math

import pytest

from edgeloc.core.registry import RegistryScreen
from edgeloc.errors import ConfigError
from edgeloc.formats.sheet import read_landmark_table, write_landmark_table
from edgeloc.runtime.config import Layer, defaults, merge
from edgeloc.runtime.factory import make_registry_screen, registry_path

TABLE = "x,y,z,roll,pitch,yaw,size_cm\n# the lobby\n2,0,2.5,0,0,0\n-2.5,-0.3,2.5,0,0,90,25\n"


def config(**landmarks):
    return merge([Layer("test", {"landmarks": landmarks})])


def test_the_default_file_turns_the_registry_on_when_it_exists(tmp_path):
    default = tmp_path / "landmarks.csv"
    assert make_registry_screen(defaults(), default=str(default)) is None  # no file: off
    default.write_text(TABLE)
    screen = make_registry_screen(defaults(), default=str(default))
    assert isinstance(screen, RegistryScreen)
    assert [c.line for c in screen.registry.codes] == [3, 4]
    assert screen.registry.codes[1].yaw == pytest.approx(math.radians(90))
    assert screen.gate_chi2 == pytest.approx(16.27)
    # "off" ignores even an existing default file
    assert make_registry_screen(config(registry="off"), default=str(default)) is None


def test_a_named_registry_must_exist(tmp_path):
    path = tmp_path / "site.csv"
    with pytest.raises(ConfigError, match=r"\[landmarks\] registry: .*site.csv: no such file"):
        registry_path(config(registry=str(path)))
    path.write_text(TABLE)
    assert registry_path(config(registry=str(path))) == str(path)
    assert len(make_registry_screen(config(registry=str(path))).registry) == 2


@pytest.mark.parametrize(
    "text, where, cause",
    [
        ("x,y,z,roll,pitch,yaw\n1,2,2.5,0,0,0\n1,2,2.5,0,zero,0\n", ":3:", "not a number"),
        ("1,2,2.5,0,0,0\n\n1,2,2.5\n", ":3:", "expected x,y,z,roll,pitch,yaw"),
        ("x,y,z,roll,pitch,yaw\n# nothing installed yet\n", "", "no landmark rows"),
        ("1,2,2.5,0,0,nan\n", ":1:", "finite"),
    ],
)
def test_a_broken_registry_is_a_config_error_naming_the_file_and_line(tmp_path, text, where, cause):
    path = tmp_path / "site.csv"
    path.write_text(text)
    with pytest.raises(ConfigError, match=cause) as err:
        make_registry_screen(config(registry=str(path)))
    assert f"{path}{where}" in str(err.value)


def test_the_table_round_trips_with_sizes(tmp_path):
    path = tmp_path / "out.csv"
    write_landmark_table(path, [(1.0, 2.0, 2.5, 0.0, 0.0, 270.0)], sizes_cm=[25.0])
    (row,) = read_landmark_table(path)
    assert row.line == 2 and row.pose == (1.0, 2.0, 2.5, 0.0, 0.0, 270.0) and row.size_cm == 25.0
