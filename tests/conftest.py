"""Suite-wide settings.

Hypothesis runs derandomized by default (the same examples every run, so CI is deterministic);
explore new examples locally with ``pytest --hypothesis-profile=explore``. Settings given on a
test itself (max_examples, deadline) still apply on top of the loaded profile.
"""

from hypothesis import HealthCheck, settings

settings.register_profile("deterministic", derandomize=True, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("explore", derandomize=False, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow], max_examples=500)
settings.load_profile("deterministic")
