"""Test-suite settings shared by every test module."""

from hypothesis import settings

# Property tests draw the same examples on every machine and every run (CI starts from a clean
# clone without hypothesis's example database): a failure found once is found again, and a run
# never fails on a new random draw alone. Tests that set their own settings keep them; this only
# supplies what they leave out.
settings.register_profile("deterministic", derandomize=True)
settings.load_profile("deterministic")
