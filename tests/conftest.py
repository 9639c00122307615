"""Shared test configuration: hypothesis draws fresh examples on a developer's machine and a
fixed, reproducible sequence in CI (CI=true), so a CI run fails the same way when re-run."""
import os

from hypothesis import settings

settings.register_profile("ci", derandomize=True, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")
