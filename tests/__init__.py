"""The test suite, a package like each of its folders: shared helpers are imported as ``tests.helpers.<module>``."""

import pytest

pytest.register_assert_rewrite("tests.helpers")  # before any helper is imported: their asserts explain themselves
