"""A plugin module that does not import (its dependency is missing)."""
import a_module_that_is_not_installed  # noqa: F401
