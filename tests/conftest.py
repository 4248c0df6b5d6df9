"""Test-suite root: its folder is on ``sys.path`` (pytest's prepend import mode), so the tests share the
helpers beside it (``browser``).

The files marked ``heavy`` run first (a stable sort; each xdist worker sorts its identical collection alike):
two workers given a long file last would otherwise finish one after the other."""


def pytest_collection_modifyitems(config, items):
    items.sort(key=lambda item: item.get_closest_marker("heavy") is None)
