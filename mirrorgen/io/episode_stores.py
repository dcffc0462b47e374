"""The episode stores ``mirror`` and ``merge`` can write beside their HDF5 output: the zarr store
(``--zarr``) and the LeRobot dataset (``--lerobot``), each an :class:`~mirrorgen.io.atomic.AtomicWriter`.

Each store's module (zarr, pyarrow, PyAV) is imported only when its store is asked for."""
from __future__ import annotations

import contextlib
from typing import Any, Mapping

from mirrorgen.io.dataset import RECENTRED_KEYS

__all__ = ["episode_arrays", "open_episode_stores"]


def episode_arrays(arrays: Mapping[str, Any]) -> dict[str, Any]:
    """A demo's arrays (by HDF5 path) as one episode of the store: ``obs/<key>`` -> ``<key>``,
    ``actions`` -> ``action`` (diffusion policy's names), the ``--recentre`` keys by
    :data:`~mirrorgen.io.dataset.RECENTRED_KEYS`; next_obs, states and the rest stay in HDF5."""
    out = {"action": arrays["actions"]}
    out.update({k[len("obs/"):]: v for k, v in arrays.items() if k.startswith("obs/")})
    out.update({RECENTRED_KEYS[k]: v for k, v in arrays.items() if k.startswith("actions_recentred")})
    return out


def open_episode_stores(stack: contextlib.ExitStack, f, *, zarr_path, image_codec: str, lerobot_path,
                        lerobot_settings, overwrite: bool, provenance: Mapping[str, Any], inputs: tuple):
    """(zarr store, LeRobot dataset), None where not asked for, entered on ``stack`` in that
    order (so they are published in the reverse order, before any output entered earlier).
    ``f`` is the open input the LeRobot features are planned from; ``inputs`` the paths the
    LeRobot dataset must not overwrite."""
    store = lerobot = None
    if zarr_path is not None:  # zarr's import costs more than mirroring a small file: only when asked
        from mirrorgen.io.zarr_store import ZarrEpisodeWriter

        store = stack.enter_context(ZarrEpisodeWriter(zarr_path, overwrite=overwrite, image_codec=image_codec,
                                                      attrs=provenance))
    if lerobot_path is not None:
        from mirrorgen.io.lerobot.features import LeRobotSettings
        from mirrorgen.io.lerobot.store import open_lerobot

        lerobot = stack.enter_context(open_lerobot(lerobot_path, f, lerobot_settings or LeRobotSettings(),
                                                   overwrite=overwrite, provenance=provenance, inputs=inputs))
    return store, lerobot
