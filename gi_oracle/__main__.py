import os
import sys

# `python -m gi_oracle` puts the current folder first on sys.path: in a student's folder their
# hypothesis.py or numpy.py would be imported by the grader. gi_oracle is found where it is installed.
_here = os.path.realpath(os.getcwd())
sys.path[:] = [p for p in sys.path if p not in ("", ".") and os.path.realpath(p) != _here]

from .cli import main  # noqa: E402

sys.exit(main())
