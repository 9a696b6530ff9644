"""Project-wide pytest options (kept cheap: nothing heavy is imported here)."""


def pytest_addoption(parser):
    parser.addoption("--regenerate-references", action="store_true", default=False,
                     help="rewrite tests/references/<scene>.exr from the oracle instead of comparing with them")
