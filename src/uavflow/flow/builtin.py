"""The built-in default flow: the ``urban`` records, generated once into the user cache.

:func:`default_flow_path` is what everything downstream calls (the environment's
default flow, the README's main job). The cache directory is
``$UAVFLOW_CACHE_DIR`` if set, else ``platformdirs.user_cache_dir("uavflow")``
(which honours ``XDG_CACHE_HOME``). File names carry a hash of the generator
config and version, so changing either regenerates; a lock file makes two
processes that race generate once, and every file is written atomically.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
from collections.abc import Iterator
from pathlib import Path

from uavflow.errors import UavflowError
from uavflow.flow.dataset import save_flow
from uavflow.flow.generate import (
    GENERATOR_VERSION,
    ChannelFlowConfig,
    simulate_channel,
    urban_config,
)

SPLITS = ("train", "heldout")
CACHE_ENV = "UAVFLOW_CACHE_DIR"


def cache_dir() -> Path:
    """The directory that holds the cached default records."""
    env = os.environ.get(CACHE_ENV)
    if env:
        return Path(env).expanduser()
    import platformdirs

    return Path(platformdirs.user_cache_dir("uavflow"))


def default_config() -> ChannelFlowConfig:
    """The generator config of the default flow."""
    return urban_config()


def config_key(cfg: ChannelFlowConfig) -> str:
    """Short hash of a generator config and the generator version."""
    text = f"{GENERATOR_VERSION}\n{cfg.to_json()}"
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def default_flow_paths() -> dict[str, Path]:
    """Where the default records are (or will be) cached, by split."""
    cfg = default_config()
    key = config_key(cfg)
    return {s: cache_dir() / f"{cfg.case}_{key}_{s}.nc" for s in SPLITS}


def default_flow_path(split: str = "train", progress: bool = True) -> Path:
    """Path of the cached default record ``split`` ("train" or "heldout").

    Both records are generated on the first call (about a minute on two cores) and
    reused afterwards.
    """
    if split not in SPLITS:
        raise UavflowError(f"unknown split {split!r}; choose one of {', '.join(SPLITS)}")
    paths = default_flow_paths()
    if not all(p.exists() for p in paths.values()):
        cfg = default_config()
        directory = paths[split].parent
        try:
            directory.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise UavflowError(f"cannot create the flow cache directory {directory}: {exc}"
                               ) from None
        with _locked(directory / f".{cfg.case}_{config_key(cfg)}.lock"):
            # Another process may have finished while this one waited for the lock.
            if not all(p.exists() for p in paths.values()):
                for suffix, ds in simulate_channel(cfg, progress=progress,
                                                   command="uavflow default flow (cache)"):
                    save_flow(ds, paths[suffix])
                    del ds
    return paths[split]


@contextlib.contextmanager
def _locked(path: Path) -> Iterator[None]:
    """An exclusive advisory lock on ``path`` (no-op where ``fcntl`` is missing)."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - Windows: the atomic renames still keep files whole
        yield
        return
    with open(path, "a+b") as fh:
        fcntl.flock(fh.fileno(), fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh.fileno(), fcntl.LOCK_UN)
