"""Where data lives: the bundled real samples and a user's own dataset roots.

Nothing is downloaded at run time (DESIGN.md, "Data"). The small real samples ship with
the repository in ``thesislib/data/samples/`` (sources and licences in its PROVENANCE.md);
a full dataset is named by a path, given as an argument or through an environment
variable, and a missing path raises an error that says what to put where.
"""
from __future__ import annotations

import os
from pathlib import Path

#: The real data samples that ship with thesislib (see ``samples/PROVENANCE.md``).
SAMPLES_DIR = Path(__file__).resolve().parent / "samples"


def sample_path(*parts: str) -> Path:
    """Path of a bundled sample file or folder, e.g. ``sample_path("kitti_object")``.

    Args:
        *parts: path components below ``SAMPLES_DIR``.

    Raises:
        FileNotFoundError: the sample does not exist (the message names the full path).
    """
    path = SAMPLES_DIR.joinpath(*parts)
    if not path.exists():
        raise FileNotFoundError(
            f"sample {path} not found; the samples ship with the repository in "
            f"{SAMPLES_DIR} (listed in PROVENANCE.md there)")
    return path


def dataset_root(env_var: str, argument: str | os.PathLike | None = None, *,
                 dataset: str = "dataset", layout: str = "") -> Path:
    """Resolve a user's dataset root from an argument, else from an environment variable.

    Args:
        env_var: environment variable consulted when ``argument`` is None,
            e.g. ``"THESISLIB_KITTI_ROOT"``.
        argument: the root the caller passed, or None.
        dataset: human-readable dataset name for the error message.
        layout: the expected folder tree, shown in the error message.

    Returns:
        The root as a ``Path`` (it exists and is a folder).

    Raises:
        FileNotFoundError: neither is given, or the folder does not exist; the message
            shows ``layout`` and both ways of naming the root.
    """
    if argument is not None:
        root, origin = Path(argument), "the root argument"
    elif os.environ.get(env_var):
        root, origin = Path(os.environ[env_var]), f"${env_var}"
    else:
        raise FileNotFoundError(
            f"no {dataset} root given: pass root=<folder> or set the environment "
            f"variable {env_var}=<folder>.\n{layout}")
    if not root.is_dir():
        raise FileNotFoundError(
            f"{dataset} root {root} (from {origin}) is not a folder. Pass root=<folder> "
            f"or set {env_var}=<folder>.\n{layout}")
    return root


def require_folders(root: Path, folders: list[str], *, dataset: str, env_var: str,
                    layout: str) -> None:
    """Raise a ``FileNotFoundError`` for the first of ``folders`` (relative to ``root``)
    that is missing, with the expected layout, so a half-copied dataset is caught at
    construction rather than at the first ``__getitem__``."""
    for folder in folders:
        path = root / folder
        if not path.exists():
            raise FileNotFoundError(
                f"{dataset}: expected {path} but it does not exist. The root "
                f"({root}; pass root=<folder> or set {env_var}=<folder>) must hold:\n"
                f"{layout}")
