#!/usr/bin/env bash
# PrairieLearn's entrypoint (info.json: externalGradingOptions.entrypoint), once per submission.
# It reads $GRADE_ROOT/student and writes $GRADE_ROOT/results/results.json; GRADE_ROOT defaults to
# /grade, so a teacher can try the question before syncing it:
#   mkdir -p trial/student && cp render.exr trial/student/ && cp -r QUESTION/tests trial/tests
#   GRADE_ROOT=trial bash trial/tests/run_grader
# gi-oracle is $GI_ORACLE when set, else gi-oracle on PATH (the grading image installs it).
ROOT="${GRADE_ROOT:-/grade}"
KIT="$ROOT/tests"
RESULTS="$ROOT/results/results.json"
mkdir -p "$ROOT/results"
python3 "$KIT/kit_grader.py" "$KIT" "$ROOT/student" "$RESULTS"
if [ ! -s "$RESULTS" ]; then  # not even Python ran: still a result, and not the student's attempt
    printf '%s\n' '{"gradable": false, "score": 0, "message": "The grading image has no Python 3: tell your teacher.", "tests": []}' > "$RESULTS"
fi
exit 0
