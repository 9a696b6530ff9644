"""python -m tests.regenerate [SCENE ...]: rewrite the stored reference images from the oracle."""

import sys

if __package__:
    from .scene_references import regenerate
else:  # run as a script from tests/
    from scene_references import regenerate


def main(argv=None):
    names = (sys.argv[1:] if argv is None else argv) or None
    for path in regenerate(names):
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
