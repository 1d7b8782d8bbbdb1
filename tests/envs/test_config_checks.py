"""Bad scenario input that used to get through: unreadable files, empty files, directories,
overlapping slots, goals the team can never reach, spawns far off a constraint.

Each one is a ConfigError naming the field (or file), at load or at construction, never a
crash from inside numpy or a silent default.
"""

import pytest
import yaml

import formation_env
from formation_env.config import load_config, scenario_path
from formation_env.errors import ConfigError


def _write(tmp_path, name, data: bytes):
    p = tmp_path / name
    p.write_bytes(data)
    return p


# ----------------------------------------------------------------------------- files


def test_non_utf8_file_is_a_config_error_naming_the_file(tmp_path):
    p = _write(tmp_path, "latin.yaml", "name: caf\xe9\n".encode("latin-1"))
    with pytest.raises(ConfigError, match=r"latin\.yaml: not UTF-8 text \(byte 0xe9 at offset 9\)"):
        load_config(p)
    with pytest.raises(ConfigError, match="not UTF-8"):
        load_config(str(p))


@pytest.mark.parametrize("text", ["", "\n\n", "# only a comment\n", "---\n"])
def test_empty_file_is_refused_not_the_all_defaults_scenario(tmp_path, text):
    p = _write(tmp_path, "empty.yaml", text.encode())
    with pytest.raises(ConfigError, match=r"empty\.yaml: the file holds no YAML document"):
        load_config(p)


def test_an_explicit_empty_mapping_is_the_all_defaults_scenario(tmp_path):
    p = _write(tmp_path, "defaults.yaml", b"{}\n")
    assert load_config(p) == load_config({})


@pytest.mark.parametrize("name", ["somedir", "looks_like.yaml"])
def test_directory_is_reported_as_a_directory(tmp_path, name):
    d = tmp_path / name
    d.mkdir()
    with pytest.raises(ConfigError, match=r"scenario: .* is a directory, not a YAML file"):
        load_config(d)
    with pytest.raises(ConfigError, match="is a directory"):
        load_config(str(d))


def test_missing_file_and_unknown_name_still_say_so(tmp_path):
    with pytest.raises(ConfigError, match=r"cannot read .*nope\.yaml \(No such file"):
        load_config(tmp_path / "nope.yaml")
    with pytest.raises(ConfigError, match="unknown scenario 'nope'"):
        load_config("nope")


def test_recipes_get_the_same_file_checks(tmp_path):
    from formation_env.agents.train import load_recipe

    bad = _write(tmp_path, "r.yaml", b"name: \xff\n")
    with pytest.raises(ConfigError, match=r"r\.yaml: not UTF-8"):
        load_recipe(bad)
    empty = _write(tmp_path, "e.yaml", b"# nothing\n")
    with pytest.raises(ConfigError, match=r"e\.yaml: the file holds no YAML document"):
        load_recipe(empty)
    with pytest.raises(ConfigError, match="is a directory"):
        load_recipe(tmp_path)


@pytest.mark.parametrize("name", ["a/b", "../up", "/abs", ".", ""])
def test_recipe_names_are_plain_folder_names(name):
    from formation_env.agents.train import load_recipe

    with pytest.raises(ConfigError, match=r"recipe: name: "):
        load_recipe({"name": name, "scenario": "u_trap"})


# ----------------------------------------------------------------------------- slots and spawns


def test_identical_formation_slots_are_refused():
    with pytest.raises(
        ConfigError, match=r"formation\.offsets: slots 0 and 1 are 0 m apart.* robots 0 and 1 into each other"
    ):
        load_config(
            "u_trap",
            {"formation.shape": "offsets", "formation.offsets": [[0, 0], [0, 0], [1, 1]]},
        )


def test_overlapping_slots_of_a_generated_shape_name_the_spacing():
    # radius 0.15: slots 0.2 m apart put two robots into each other
    with pytest.raises(ConfigError, match=r"formation\.spacing: .*line formation.*0\.2 m apart"):
        load_config("corridor", {"formation.shape": "line", "formation.spacing": 0.2})
    with pytest.raises(ConfigError, match=r"formation\.radius: "):
        load_config(
            "corridor", {"formation.shape": "ring", "formation.radius": 0.1, "formation.spacing": 0.8}
        )


def test_overlapping_slots_are_fine_when_nothing_drives_robots_to_them():
    # no formation field and a centroid goal: the slots only place the spawn, spread by positions
    cfg = load_config(
        "rigid_transport",
        {
            "constraints": [],
            "formation.shape": "offsets",
            "formation.offsets": [[0, 0], [0, 0], [1, 1], [1, -1]],
            "robots.spawn.positions": [[0, 0], [0, 1], [1, 0], [1, 1]],
        },
    )
    assert cfg.formation.offsets[0] == cfg.formation.offsets[1]


def test_overlapping_spawn_positions_are_refused():
    with pytest.raises(
        ConfigError, match=r"robots\.spawn\.positions: robots 0 and 2 start 0\.1 m apart"
    ):
        load_config(
            "paper_circle",
            {"robots.spawn.positions": [[-0.347, -1.970], [1.0, -1.732], [-0.347, -1.870]]},
        )


# ----------------------------------------------------------------------------- goals


def _pillar_at_goal(name, radius, **more):
    cfg = load_config(name)
    g = cfg.goal.point
    obstacles = [o.model_dump() for o in cfg.obstacles]
    obstacles.append({"type": "circle", "center": list(g), "radius": radius})
    return {"obstacles": obstacles, **more}


@pytest.mark.parametrize("metric", ["euclidean", "geodesic"])
def test_goal_inside_an_obstacle_is_refused_at_construction(metric):
    over = _pillar_at_goal("u_trap", 1.0, **{"reward.progress_metric": metric})
    cfg = load_config("u_trap", over)  # loads: the check needs the world's geometry
    with pytest.raises(ConfigError, match=r"goal\.point: robot \d's target .* inside an obstacle .*: obstacle 3 \(circle\), clearance -"):
        formation_env.parallel_env(cfg)


def test_centroid_goal_inside_an_obstacle_is_refused():
    over = _pillar_at_goal("rigid_transport", 0.6)
    with pytest.raises(ConfigError, match=r"goal\.point: robot \d's target .* inside an obstacle .*: obstacle 3 \(circle\)"):
        formation_env.parallel_env("rigid_transport", overrides=over)


def test_goal_outside_the_arena_is_refused():
    with pytest.raises(ConfigError, match=r"goal\.point: robot \d's target .* outside the arena of obstacle 0"):
        formation_env.parallel_env("rigid_transport", overrides={"goal.point": [30.0, 0.0]})


def test_a_ring_around_a_pillar_at_the_goal_is_fine():
    # the goal point is inside the pillar, but every robot's target (goal + slot) is clear of it
    over = _pillar_at_goal(
        "u_trap", 0.3, **{"formation.shape": "ring", "formation.radius": 0.8}
    )
    env = formation_env.parallel_env("u_trap", overrides=over)
    env.reset(seed=0)


def test_a_moving_obstacle_over_the_goal_at_the_start_is_fine():
    cfg = load_config("moving_goal")
    assert any(o.motion is not None for o in cfg.obstacles)
    formation_env.parallel_env(cfg)


# ----------------------------------------------------------------------------- constraints


def test_spawn_far_off_a_circle_constraint_names_the_constraint():
    over = {"robots.spawn.positions": [[20.0, 0.0], [20.0, 1.0], [20.0, -1.0]]}
    with pytest.raises(
        ConfigError,
        match=r"constraints\.0 \(circle\): robot \d's nominal spawn .* is 1\d\.\d m from where the constraint holds",
    ):
        formation_env.parallel_env("paper_circle", overrides=over)


def test_a_single_robot_circle_far_from_the_spawn_is_refused():
    over = {"constraints": [{"type": "circle", "robots": [0], "center": [20.0, 0.0], "radius": 1.0}]}
    with pytest.raises(ConfigError, match=r"constraints\.0 \(circle\): robot 0's nominal spawn"):
        formation_env.parallel_env("u_trap", overrides=over)


def test_spawns_near_their_constraints_still_load():
    # paper_circle's positions are rounded to 3 decimals: 0.4 mm off the circle, projected on
    formation_env.parallel_env("paper_circle").reset(seed=0)


# ----------------------------------------------------------------------------- nothing shipped breaks


def test_every_shipped_recipe_scenario_builds():
    from formation_env.agents.train import list_recipes, load_recipe

    for name in list_recipes():
        r = load_recipe(name)
        formation_env.parallel_env(load_config(r.scenario, r.scenario_overrides()))


def test_shipped_yaml_files_read_as_utf8():
    for name in formation_env.list_scenarios():
        yaml.safe_load(scenario_path(name).read_text(encoding="utf-8"))
