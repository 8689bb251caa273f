"""Fixtures of the hostile suite (helpers live in hostile_helpers.py)."""

from hostile_helpers import tmpdir_env, umask_022, user_net  # noqa: F401  (fixtures)
