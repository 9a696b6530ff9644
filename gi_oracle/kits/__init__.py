"""Course-platform kits: the files `gi-oracle autograder` copies into a Gradescope autograder zip
or a PrairieLearn question (package data, read with importlib.resources).

- `kit_grader.py`: grades one submission and always writes the platform's results file (standard
  library only: it runs gi-oracle as a separate process, so a crash there is still a result);
- `run_autograder.sh`, `setup.sh`: Gradescope's two scripts; `run_grader.sh`: PrairieLearn's entrypoint;
- `Dockerfile`: PrairieLearn's grading image (gi-oracle installed from the kit's wheel).
"""
