"""Writing a file so that a kill mid-write leaves the old file or the new one, never half of one.

Resume state, manifests, metrics and the evaluation cache are all rewritten while a long run goes on,
and a session's end kills that run at any moment. Each of them is written to a temporary file beside
the target (same folder, so the rename cannot cross file systems) and renamed over it only once the
writer returned; if the writer raises, the temporary file is removed and the target is untouched.

The temporary name is unique and ends in ``.tmp`` (what shipping a run folder skips), so two writers
of the same target cannot write into one temporary file. It guards against a killed process, not a
power cut: nothing is fsynced.

``checkpoint.py`` and ``bc.py`` still rename by hand: their bytes are in the evaluation cache's key
(``eval_cache.CODE_FILES``), so moving them onto this helper replays every cached game; do it with the
next change to the loaders.
"""

from __future__ import annotations

import contextlib
import os
import secrets
from collections.abc import Iterator
from pathlib import Path


@contextlib.contextmanager
def atomic_write(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path to write ``path``'s new content to; it replaces ``path`` when the block ends
    without an exception, and is deleted when it raises."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # The writer creates the file itself, so it gets the usual permissions (mkstemp's would be 0600).
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
