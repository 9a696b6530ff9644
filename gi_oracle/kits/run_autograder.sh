#!/usr/bin/env bash
# Gradescope runs this once per submission. It reads $AUTOGRADER_ROOT/submission and writes
# $AUTOGRADER_ROOT/results/results.json; AUTOGRADER_ROOT defaults to /autograder, so a teacher can
# try the kit before uploading it:  AUTOGRADER_ROOT=dir bash dir/source/run_autograder
# gi-oracle is $GI_ORACLE when set, else the one setup.sh installed, else gi-oracle on PATH.
ROOT="${AUTOGRADER_ROOT:-/autograder}"
KIT="$ROOT/source"
RESULTS="$ROOT/results/results.json"
mkdir -p "$ROOT/results"
if [ -z "${GI_ORACLE:-}" ] && [ -x "$ROOT/gi-oracle-venv/bin/gi-oracle" ]; then
    export GI_ORACLE="$ROOT/gi-oracle-venv/bin/gi-oracle"
fi
if [ -d "$ROOT/student-numpy" ]; then  # the NumPy an unprivileged user's code imports (setup.sh)
    export GI_ORACLE_STUDENT_NUMPY="${GI_ORACLE_STUDENT_NUMPY:-$ROOT/student-numpy}"
fi
PYTHON="python3"
if [ -x "$ROOT/gi-oracle-venv/bin/python" ]; then
    PYTHON="$ROOT/gi-oracle-venv/bin/python"
fi
"$PYTHON" "$KIT/kit_grader.py" "$KIT" "$ROOT/submission" "$RESULTS"
if [ ! -s "$RESULTS" ]; then  # not even Python ran: still a result, and who must act
    printf '%s\n' '{"score": 0, "output": "The autograder could not start Python (setup.sh did not install it): tell your teacher; your submission was not graded.", "tests": []}' > "$RESULTS"
fi
exit 0
