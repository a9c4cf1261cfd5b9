"""Keep the committed notebooks small and readable: ``make notebooks`` runs this after executing.

    python tests/compact_notebooks.py notebooks/*.ipynb

* Streams are merged and carriage returns resolved the way nbval reads them
  (``nbval.plugin.coalesce_streams``), so a tqdm bar is stored in its final state only,
  not as thousands of intermediate updates.
* PNG figures are re-encoded with a 256-colour palette where that is smaller. nbval does not
  compare images and the book re-executes the notebooks, so only the stored copy shrinks.

The limits it keeps to are checked by ``tests/test_notebooks.py``.
"""
from __future__ import annotations

import base64
import io
import sys
from pathlib import Path

import nbformat
from nbval.plugin import coalesce_streams
from PIL import Image


def smaller_png(encoded: str) -> str:
    """The PNG re-encoded with an adaptive 256-colour palette, or unchanged if that is not smaller."""
    raw = base64.b64decode(encoded)
    image = Image.open(io.BytesIO(raw))
    if image.mode == "P":  # already a palette image: compacted before
        return encoded
    rgb = image.convert("RGB")  # figures are opaque; an alpha channel only adds bytes
    buffer = io.BytesIO()
    rgb.quantize(colors=256, method=Image.Quantize.FASTOCTREE).save(buffer, format="PNG", optimize=True)
    packed = buffer.getvalue()
    return base64.b64encode(packed).decode("ascii") if len(packed) < len(raw) else encoded


def compact(path: Path) -> tuple[int, int]:
    """Rewrite ``path`` in place; returns its size in bytes before and after."""
    before = path.stat().st_size
    notebook = nbformat.read(path, as_version=4)
    for cell in notebook.cells:
        if cell.cell_type != "code":
            continue
        cell.outputs = coalesce_streams(cell.outputs)
        for output in cell.outputs:
            data = output.get("data", {})
            if "image/png" in data:
                data["image/png"] = smaller_png(data["image/png"])
    nbformat.write(notebook, path)
    return before, path.stat().st_size


if __name__ == "__main__":
    for name in sys.argv[1:]:
        old, new = compact(Path(name))
        print(f"{name}: {old / 1e6:.2f} MB -> {new / 1e6:.2f} MB")
