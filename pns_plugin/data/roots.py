"""Locating the data root.

The data root is the folder that holds the dataset folders (``eth_ucy_sgan/``, ``eth_ucy_srlstm/``,
...). It is never hard-coded: it comes from an explicit argument or from the ``PNS_DATA_ROOT``
environment variable.
"""

from __future__ import annotations

import os
import pathlib

from pns_plugin.data.errors import DataRootError

__all__ = ["DATA_ROOT_ENV", "resolve_data_root", "dataset_dir"]

#: Environment variable consulted when no explicit data root is given.
DATA_ROOT_ENV = "PNS_DATA_ROOT"


def resolve_data_root(data_root: str | os.PathLike | None = None) -> pathlib.Path:
    """Return the data root as an existing directory.

    Order: the explicit ``data_root`` argument, else the ``PNS_DATA_ROOT`` environment variable.

    Raises:
        DataRootError: neither is set, or the chosen path is not a directory.
    """
    if data_root is not None and os.fspath(data_root) != "":
        source = "the data_root argument"
        root = pathlib.Path(data_root).expanduser()
    else:
        env = os.environ.get(DATA_ROOT_ENV, "")
        if not env:
            raise DataRootError(
                "no data root given: pass data_root=... (the folder that contains eth_ucy_sgan/ and "
                f"eth_ucy_srlstm/) or set the environment variable {DATA_ROOT_ENV} to that folder"
            )
        source = f"the environment variable {DATA_ROOT_ENV}"
        root = pathlib.Path(env).expanduser()
    if not root.is_dir():
        what = "does not exist" if not root.exists() else "is not a directory"
        raise DataRootError(
            f"data root {root} (from {source}) {what}; expected a folder that contains the dataset "
            f"folders (e.g. eth_ucy_sgan/, eth_ucy_srlstm/). Pass data_root=... or set {DATA_ROOT_ENV}"
        )
    return root


def dataset_dir(root: str | os.PathLike, name: str, expected: str = "") -> pathlib.Path:
    """Return ``root / name``, checking that it is a directory.

    Args:
        root: the data root (see :func:`resolve_data_root`).
        name: the dataset folder name, e.g. ``"eth_ucy_srlstm"``.
        expected: optional description of the expected content, added to the error message.

    Raises:
        DataRootError: the folder is missing; the message names the full expected path.
    """
    path = pathlib.Path(root) / name
    if not path.is_dir():
        msg = f"dataset folder {path} not found: expected a folder named {name!r} inside the data root {root}"
        if expected:
            msg += f" holding {expected}"
        raise DataRootError(msg)
    return path
