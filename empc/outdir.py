"""Output folders: which folder empc may replace, checked before any work, and the atomic write.

An output folder named by the user (``empc build -o DIR``) is replaced only when it is
certainly empc's to replace:

* it does not exist (its nearest existing ancestor must then be a writable folder); or
* it is an empty folder; or
* it is a folder that empc wrote: it carries empc's marker, a ``build.json`` holding a JSON
  object with the keys ``empc_version`` and ``files`` (what :func:`empc.build.build` always
  writes), and every entry in it is a regular file named ``build.json`` or listed in
  ``files``. A file the user added to such a folder makes it foreign: replacing the folder
  would delete that file.

Anything else — a folder holding any other file, a regular file, a symbolic link, a folder
that cannot be written — is refused with :class:`OutputDirError` (a ``ValueError`` whose
one-line message names the path and the reason), and :func:`check_output_dir` is meant to be
called before the expensive stages so that nothing is solved for an output that will be
refused.

:func:`write_output_dir` writes the files into a fresh temporary folder beside the target and
renames it into place; an existing (checked) target is moved aside first and removed
afterwards, so a reader sees either the old or the new folder, never a mix, and a failure
leaves the old folder as it was. The new folder and its files are created with ``mkdir`` /
``open`` modes ``0o777`` / ``0o666``, so their permissions follow the process umask
(``tempfile.mkdtemp`` would give ``0o700`` whatever the umask).
"""

from __future__ import annotations

import errno
import json
import os
import secrets
import shutil
from collections.abc import Mapping
from pathlib import Path

__all__ = ["MARKER", "OutputDirError", "check_output_dir", "write_output_dir"]

#: The marker file of a folder empc wrote.
MARKER = "build.json"


class OutputDirError(ValueError):
    """The output folder is not empc's to replace, or cannot be written (one-line message)."""


def _marker_files(out: Path, marker: str = MARKER) -> set[str] | None:
    """The file names listed by ``out/<marker>`` if it is empc's marker, else ``None``."""
    path = out / marker
    if not path.is_file() or path.is_symlink():
        return None
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError):
        return None
    if not isinstance(doc, dict) or "empc_version" not in doc or not isinstance(doc.get("files"), list):
        return None
    if not all(isinstance(f, str) for f in doc["files"]):
        return None
    return set(doc["files"]) | {marker}


def _probe_writable(folder: Path, what: str) -> None:
    """Create and remove a folder in ``folder``: the one test of writability that holds for
    every user (root included) and every file system (a read-only mount gives ``EROFS``)."""
    probe = folder / f".empc-probe-{secrets.token_hex(6)}"
    try:
        os.mkdir(probe)
        os.rmdir(probe)
    except OSError as exc:
        raise OutputDirError(f"{what}: {str(folder)!r} is not writable ({exc.strerror or exc})") from None


def check_output_dir(out_dir: str | os.PathLike, what: str = "output folder", marker: str = MARKER) -> Path:
    """Check that ``out_dir`` may be (re)placed by empc (see the module docstring).

    Parameters
    ----------
    out_dir : path
        The folder to be written.
    what : str
        How the folder is named in messages (e.g. ``"-o"``).
    marker : str
        The marker file of this kind of folder (``build.json`` for ``empc build``,
        ``campaign.json`` for ``empc report``): a JSON object with ``empc_version`` and ``files``.

    Returns
    -------
    Path
        ``out_dir`` as a path.

    Raises
    ------
    OutputDirError
        With a one-line message naming the path and why it is refused.
    """
    out = Path(os.path.abspath(out_dir))  # "." and "a/.." name their folder, not ""
    if out.is_symlink():
        raise OutputDirError(f"{what}: {str(out)!r} is a symbolic link; name the folder itself")
    if out.exists():
        if not out.is_dir():
            raise OutputDirError(f"{what}: {str(out)!r} is a file, not a folder; empc writes a folder "
                                 f"there and does not replace files")
        try:
            entries = sorted(os.listdir(out))
        except OSError as exc:
            raise OutputDirError(f"{what}: cannot read {str(out)!r} ({exc.strerror or exc})") from None
        if entries:
            allowed = _marker_files(out, marker)
            if allowed is None:
                raise OutputDirError(
                    f"{what}: {str(out)!r} is not empty and was not written by empc (no empc "
                    f"{marker}); refusing to replace it — name a new or empty folder")
            foreign = [e for e in entries
                       if e not in allowed or (out / e).is_symlink() or not (out / e).is_file()]
            if foreign:
                raise OutputDirError(
                    f"{what}: {str(out)!r} holds {foreign[0]!r}, which empc did not write; "
                    f"refusing to replace the folder (move that file away or name another folder)")
            _probe_writable(out, what)  # its files are removed when it is replaced
        parent = out.parent
    else:
        parent = out.parent
        while not parent.exists():
            if parent.is_symlink():  # a dangling link
                raise OutputDirError(f"{what}: {str(parent)!r} is a dangling symbolic link")
            parent = parent.parent
        if not parent.is_dir():
            raise OutputDirError(f"{what}: {str(parent)!r} is a file, not a folder")
    _probe_writable(parent, what)
    return out


def _mkdir_fresh(parent: Path, stem: str) -> Path:
    """A new folder ``parent/.<stem>.tmp-<random>`` created with mode 0o777 & ~umask."""
    for _ in range(100):
        path = parent / f".{stem}.tmp-{secrets.token_hex(6)}"
        try:
            os.mkdir(path, 0o777)
            return path
        except FileExistsError:
            continue
    raise OutputDirError(f"cannot create a temporary folder in {str(parent)!r}")


def write_output_dir(out_dir: str | os.PathLike, files: Mapping[str, str | bytes],
                     what: str = "output folder", marker: str = MARKER) -> Path:
    """Write ``files`` (name → text, or bytes for binary files) as the folder ``out_dir``, atomically.

    Without the ``marker`` file among ``files`` (see :func:`check_output_dir`) the folder is
    written once and refused as foreign afterwards.

    ``out_dir`` is checked again (:func:`check_output_dir`) just before it is replaced, so a
    file that appeared during the build is not deleted. Names must be plain file names.

    Raises
    ------
    OutputDirError
        The folder is refused, or writing failed (then nothing is changed: the temporary
        folder is removed and an existing output is left as it was).
    """
    out = Path(os.path.abspath(out_dir))
    for name in files:
        if not isinstance(name, str) or not name or Path(name).name != name or name in (".", ".."):
            raise ValueError(f"files: {name!r} is not a plain file name")
    check_output_dir(out, what, marker)
    parent = out.parent
    try:
        parent.mkdir(parents=True, exist_ok=True)  # mode 0o777 & ~umask
    except OSError as exc:
        raise OutputDirError(f"{what}: cannot create {str(parent)!r} ({exc.strerror or exc})") from None
    tmp = _mkdir_fresh(parent, out.name)
    old = None
    try:
        for name in sorted(files):
            data = files[name]
            if isinstance(data, bytes):
                with open(tmp / name, "wb") as fh:
                    fh.write(data)
            else:
                with open(tmp / name, "w", encoding="utf-8", newline="\n") as fh:
                    fh.write(data)
        if out.exists():
            old = parent / f".{out.name}.old-{secrets.token_hex(6)}"
            os.rename(out, old)
        os.rename(tmp, out)
    except BaseException as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        if old is not None and old.exists() and not out.exists():
            os.rename(old, out)
        if isinstance(exc, OSError):
            raise OutputDirError(f"{what}: writing {str(out)!r} failed ({exc.strerror or exc}); "
                                 f"nothing was changed") from None
        raise
    if old is not None:
        errors = []
        shutil.rmtree(old, onerror=lambda fn, p, info: errors.append((p, info[1])))
        if errors or old.exists():
            p, e = errors[0] if errors else (old, OSError(errno.ENOTEMPTY, "not empty"))
            raise OutputDirError(f"{what}: {str(out)!r} was written, but the previous folder, moved "
                                 f"to {str(old)!r}, could not be removed ({p}: {e})")
    return out
