import os
import sys

os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, os.path.dirname(__file__))  # so tests can import the shared helpers (reference, strategies)

# CI runs the property tests derandomized, so a green submission cannot turn red on a new random draw; local
# runs keep exploring fresh examples (that is how the edge cases fixed so far were found).
from hypothesis import settings  # noqa: E402

settings.register_profile("ci", derandomize=True, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")
