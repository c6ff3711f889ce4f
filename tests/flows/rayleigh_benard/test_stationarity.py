"""The spin-up criterion (migration.flows.rayleigh_benard.stationarity)."""

from migration.flows.rayleigh_benard import stationarity


def test_the_spinup_criterion_finds_where_the_kinetic_energy_settles():
    t = [0.5 * k for k in range(1, 201)]  # a spin-up of 100 free-fall times
    settles_at_50 = stationarity.stationarity(t, [min(x, 50.0) for x in t], 100.0)
    assert settles_at_50["met"] and settles_at_50["settled_from"] == 50.0
    still_rising = stationarity.stationarity(t, [1.0 + x for x in t], 100.0)
    assert not still_rising["met"]
