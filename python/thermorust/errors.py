"""Errors shared by the layers: a user's input that cannot be used, told apart from a bug."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator


class UserInputError(ValueError):
    """A configuration, scenario, model file or argument that cannot be used. The message names
    the input, the value and what is allowed; the CLI prints it as one line and exits with 2."""


@contextlib.contextmanager
def user_input(what: str) -> Iterator[None]:
    """ValueErrors raised while reading the user's input are user errors, named by ``what``;
    ValueErrors anywhere else are bugs and keep their traceback."""
    try:
        yield
    except UserInputError:
        raise
    except (ValueError, FileNotFoundError) as err:
        raise UserInputError(f"{what}: {err}") from err
