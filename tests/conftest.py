"""Test-suite root: its folder is on ``sys.path`` (pytest's prepend import mode), so the tests share the
helpers beside it (``browser``)."""
