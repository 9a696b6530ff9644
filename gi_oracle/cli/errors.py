"""How a command ends early, and the one place that maps exceptions to the exit codes of docs/command_line.md §Exit codes.

The library (images, scenes, reference, validators, benchmarks) raises exceptions of its own, all
subclasses of ValueError, and knows nothing of exit codes; the command line turns them into one
message and exit 2 here.
"""

import sys
from pathlib import Path


class UsageError(Exception):
    """Unusable input found by the command line itself (a wrong option, an unwritable output): exit 2."""

    exit_code = 2


class CheckFailed(Exception):
    """A check ran and failed: exit 1 with this message."""

    exit_code = 1


def output_path(path, option, suffixes=None) -> Path | None:
    """An output file the command may write: None stays None; the suffix must be one of `suffixes`
    (when given) and the folder must exist, else UsageError naming the option and the file."""
    if path is None:
        return None
    path = Path(path)
    if suffixes is not None and path.suffix.lower() not in suffixes:
        raise UsageError(f"{option} {path}: unknown format {path.suffix!r}; "
                         f"the file must end in {' or '.join(suffixes)}")
    folder = path.absolute().parent
    if not folder.is_dir():
        raise UsageError(f"{option} {path}: the folder {folder} does not exist")
    return path


# (module, exception name): the library's "unusable input" errors. Looked up in sys.modules only:
# an exception of a module that was never imported cannot have been raised, and --help stays instant.
INPUT_ERRORS = (
    ("gi_oracle.images", "ImageError"),
    ("gi_oracle.scenes.loader", "SceneError"),
    ("gi_oracle.scenes.meshes", "MeshError"),
    ("gi_oracle.reference.estimator", "SamplingError"),
    ("gi_oracle.reference.tree", "PixelError"),
    ("gi_oracle.reference.whitted", "DepthError"),
    ("gi_oracle.reference.execution.trees", "DepthError"),
    ("gi_oracle.scenes.export", "ExportError"),
    ("gi_oracle.reference.radiosity.solution", "MatrixTooLarge"),
    ("gi_oracle.benchmarks.grading", "GradingError"),
    ("gi_oracle.benchmarks.rays", "RaySetError"),
    ("gi_oracle.validators.student", "StudentImportError"),
    ("gi_oracle.validators.statistics", "StatisticsInputError"),
    ("gi_oracle.validators.sandbox", "SandboxError"),
)


def _input_error_types():
    for module, name in INPUT_ERRORS:
        cls = getattr(sys.modules.get(module), name, None)
        if isinstance(cls, type):
            yield cls


def exit_code(error: BaseException) -> int | None:
    """The exit code for an exception that ends a command with a message, None for an internal error."""
    if isinstance(error, (UsageError, CheckFailed)):
        return error.exit_code
    if isinstance(error, tuple(_input_error_types())):
        return 2
    return None
