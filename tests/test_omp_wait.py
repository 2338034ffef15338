"""surfels.omp_wait: the bounded OpenMP spin is set only where the user set nothing."""

from surfels.omp_wait import DEFAULT_SPINCOUNT, bound_openmp_spinning


def test_bounded_spin_is_the_default_and_a_users_setting_is_kept():
    env = {}
    bound_openmp_spinning(env)
    assert env == {"GOMP_SPINCOUNT": DEFAULT_SPINCOUNT}
    env = {"OMP_WAIT_POLICY": "ACTIVE"}
    bound_openmp_spinning(env)
    assert env == {"OMP_WAIT_POLICY": "ACTIVE"}
    env = {"GOMP_SPINCOUNT": "5000"}
    bound_openmp_spinning(env)
    assert env == {"GOMP_SPINCOUNT": "5000"}
