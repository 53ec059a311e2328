"""What every recording module shares: the info/metadata keys, the errors, the dataset location.

No PyBullet and no Minari at import time (the loaders only read datasets).
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path

LABEL_KEY = "label"
STATE_KEY = "sim_state"
METADATA_KEY = "sfm_recording"
STAGING_DIR = ".sfm-staging"  # under the datasets root; hidden, so Minari's listing skips it


class DatasetError(RuntimeError):
    """A dataset is missing, malformed, or lacks what a loader needs (the message names it)."""


class DatasetExistsError(DatasetError):
    """The dataset id is taken and ``overwrite`` was not given."""


@contextlib.contextmanager
def minari_path(data_path: str | os.PathLike | None) -> Iterator[None]:
    """Set ``MINARI_DATASETS_PATH`` to ``data_path`` (if given) for the duration."""
    if data_path is None:
        yield
        return
    root = Path(data_path).expanduser().resolve()
    if root.exists() and not root.is_dir():
        raise ValueError(f"data path {root} is a file; it must be a directory (the datasets "
                         "root, created if missing).")
    old = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(root)
    try:
        yield
    finally:
        if old is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = old


def check_id(dataset_id: str) -> None:
    """Raise ``ValueError`` unless ``dataset_id`` is a Minari id ``namespace/name-vN``."""
    from minari.dataset.minari_dataset import parse_dataset_id

    try:
        parse_dataset_id(dataset_id)
    except (ValueError, TypeError) as exc:
        raise ValueError(
            f"dataset id {dataset_id!r} is malformed: Minari ids look like "
            "'namespace/name-v0' (e.g. 'sfm/puma-calibrate/scripted-v0'), the version is needed."
        ) from exc


def datasets_root() -> Path:
    """Minari's datasets root (``MINARI_DATASETS_PATH`` or ``~/.minari/datasets``)."""
    from minari.storage.datasets_root_dir import get_dataset_path

    return Path(get_dataset_path())


def dataset_location(dataset_id: str, data_path: str | os.PathLike | None = None) -> Path:
    """The directory a dataset id lives in (``<MINARI_DATASETS_PATH or data_path>/<id>``)."""
    check_id(dataset_id)
    from minari.storage.datasets_root_dir import get_dataset_path

    with minari_path(data_path):
        return Path(get_dataset_path(dataset_id))
