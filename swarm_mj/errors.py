"""The one user-error type of the project.

Every problem a user can fix (a bad flag, config value, robot file, codec, recording or
output path) raises ``UserError`` or a subclass, with one message that names the problem and
the fix. The command line (``swarm_mj/cli.py``) prints it as one line and exits with 2; any
other exception is a bug and keeps its traceback.

It subclasses ``ValueError`` so that code and tests written against the older
``ValueError``s of the library keep working.
"""

from __future__ import annotations


class UserError(ValueError):
    """A bad input the user can fix: one message naming the problem and the fix."""


class UnknownKeyError(UserError, TypeError):
    """An unknown config key (also a ``TypeError``, as an unexpected keyword argument is)."""


EXIT_USER_ERROR = 2
"""The exit status of every command for a ``UserError``."""


class ConfigError(UserError):
    """A config value outside its meaning: the message names the field, the value and the
    valid range."""
