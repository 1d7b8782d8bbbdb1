"""Seeds: None or a non-negative integer (numpy integers too), else a SeedError naming ``seed``.

Every front end checks its seed where it is given — PettingZoo ``reset``, the AEC form, the
Gymnasium env, the VecEnv's ``seed`` and constructor, ``make_vec_env`` — so a bad seed fails
at once with the argument's name, not later inside numpy's ``SeedSequence``.
"""

import gymnasium
import numpy as np
import pytest

import formation_env
from formation_env.envs._seeding import check_seed
from formation_env.errors import FormationError, SeedError

BAD = [
    (-1, "negative"),
    (-5, "negative"),
    (1.5, "float"),
    (2.0, "float"),
    ("abc", "str"),
    ("3", "str"),
    (True, "bool"),
    (False, "bool"),
    (np.int64(-2), "negative"),
    (np.float64(3.0), "float64"),
    ([1, 2], "list"),
]
GOOD = [0, 7, 2**70, np.int64(3), np.uint32(4), None]


@pytest.mark.parametrize("seed, kind", BAD)
def test_check_seed_rejects_by_name(seed, kind):
    with pytest.raises(SeedError, match=rf"^seed: expected None or a non-negative integer, got .*{kind}"):
        check_seed(seed)
    # a SeedError is a ValueError (the Gymnasium / PettingZoo convention) and a FormationError
    assert issubclass(SeedError, ValueError) and issubclass(SeedError, FormationError)


@pytest.mark.parametrize("seed", GOOD)
def test_check_seed_accepts_ints_and_none(seed):
    out = check_seed(seed)
    assert out is None if seed is None else (type(out) is int and out == int(seed))


@pytest.mark.parametrize("seed, kind", BAD)
def test_parallel_and_aec_reset(seed, kind):
    env = formation_env.parallel_env("corridor")
    with pytest.raises(SeedError, match=r"^seed: .*" + kind):
        env.reset(seed=seed)
    aec = formation_env.env("corridor")
    with pytest.raises(SeedError, match=r"^seed: "):
        aec.reset(seed=seed)


@pytest.mark.parametrize("seed, kind", BAD)
def test_gymnasium_reset(seed, kind):
    env = gymnasium.make("formation_env/corridor-v0")
    with pytest.raises(SeedError, match=r"^seed: .*" + kind):
        env.reset(seed=seed)


@pytest.mark.parametrize("seed, kind", BAD)
def test_vec_env_seed_at_construction(seed, kind):
    with pytest.raises(SeedError, match=r"^seed: .*" + kind):
        formation_env.make_vec_env("corridor", 2, seed=seed)
    from formation_env.envs.vec import FormationVecEnv

    with pytest.raises(SeedError, match=r"^seed: "):
        FormationVecEnv(formation_env.load_config("corridor"), 2, seed=seed)
    venv = formation_env.make_vec_env("corridor", 2)
    with pytest.raises(SeedError, match=r"^seed: "):
        venv.seed(seed)


def test_numpy_integer_seeds_reproduce_python_ints():
    a = formation_env.parallel_env("corridor")
    b = formation_env.parallel_env("corridor")
    oa, _ = a.reset(seed=np.int64(11))
    ob, _ = b.reset(seed=11)
    assert all(np.array_equal(oa[k], ob[k]) for k in oa)
    venv = formation_env.make_vec_env("corridor", 2, seed=np.uint16(5))
    ref = formation_env.make_vec_env("corridor", 2, seed=5)
    assert np.array_equal(venv.reset(), ref.reset())
