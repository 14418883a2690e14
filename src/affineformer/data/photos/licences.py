"""Licence checks: each photo's licence is re-read from its package on every run.

Debian packages: the machine-readable (DEP-5) ``copyright`` file. scikit-image: the docstrings of
``skimage/data/_fetchers.py``. Plasma wallpapers also carry a ``metadata.json`` licence, recorded as
well. A statement that no longer says what was reviewed raises :class:`LicenceMismatchError`.
"""

from __future__ import annotations

import ast
import fnmatch
import json
import posixpath

from .sources import Photo, Source

# Licences under which the photo may be shipped / used with attribution only (no share-alike).
PERMISSIVE = {"CC0-1.0", "CC-BY-4.0", "public-domain", "no-known-copyright-restrictions", "MIT"}

# What a wheel's METADATA must say for each licence id (a classifier; checked on every run).
_CLASSIFIERS = {"MIT": "Classifier: License :: OSI Approved :: MIT License"}

# What the skimage docstrings must say for each licence id (checked on every run).
_SKIMAGE_PHRASES = {
    "CC0-1.0": ("CC0",),
    "public-domain": ("public domain",),
    "no-known-copyright-restrictions": ("No known copyright restrictions",),
}


class LicenceMismatchError(RuntimeError):
    """Raised when a package's copyright statement no longer says what was reviewed."""


def is_copyleft(licence: str) -> bool:
    """True for every licence not in :data:`PERMISSIVE` (share-alike, GPL, ...)."""
    return licence not in PERMISSIVE


def parse_dep5(text: str) -> list[dict[str, str]]:
    """Paragraphs of a machine-readable debian/copyright file (continuation lines joined)."""
    paras: list[dict[str, str]] = []
    cur: dict[str, str] = {}
    key = None
    for line in text.splitlines():
        if not line.strip():
            if cur:
                paras.append(cur)
            cur, key = {}, None
            continue
        if line[0] in " \t" and key is not None:
            cur[key] += "\n" + line.strip()
        elif ":" in line:
            key, val = line.split(":", 1)
            key = key.strip()
            cur[key] = val.strip()
    if cur:
        paras.append(cur)
    return paras


def dep5_lookup(paras: list[dict[str, str]], path: str) -> tuple[str, str]:
    """(licence, copyright) of the last `Files:` paragraph whose pattern matches `path`.

    A pattern matches when it is ``*``, when it matches a suffix of the installed path
    (``nature/Aqua.jpg`` ~ ``usr/share/backgrounds/mate/nature/Aqua.jpg``) or, since upstream
    folders are often flattened on install (``16.04/x.jpg`` -> ``usr/share/backgrounds/x.jpg``),
    when its file name has no wildcard and equals the installed file name.
    """
    base = posixpath.basename(path)
    hit = None
    for p in paras:
        files = p.get("Files")
        if not files:
            continue
        for pat in files.split():
            pbase = posixpath.basename(pat)
            if (pat == "*" or fnmatch.fnmatchcase(path, "*/" + pat)
                    or (not any(c in pbase for c in "*?[") and pbase == base)):
                hit = p
                break
    if hit is None:
        raise LicenceMismatchError(f"no Files: paragraph covers {path}")
    licence = hit.get("License", "").splitlines()[0].strip()
    return licence, " ".join(hit.get("Copyright", "").split())


def check_deb_licence(src: Source, photo: Photo, copyright_text: str) -> tuple[str, str, str]:
    """Return (licence, copyright, detail) after checking it against the reviewed table."""
    paras = parse_dep5(copyright_text)
    path = photo.tiles[0] if photo.tiles else photo.path
    licence, holder = dep5_lookup(paras, path)
    if licence != photo.licence:
        raise LicenceMismatchError(
            f"{src.package}: {path}: copyright file now says {licence!r}, reviewed {photo.licence!r}"
        )
    detail = f"Debian copyright file {src.licence_file}"
    return licence, holder, detail


def plasma_metadata_licence(meta: bytes) -> tuple[str, str]:
    """(licence, authors) of a Plasma wallpaper's ``metadata.json``."""
    data = json.loads(meta.decode("utf-8"))
    kp = data.get("KPlugin", {})
    authors = ", ".join(a.get("Name", "") for a in kp.get("Authors", []))
    return kp.get("License", ""), authors


def check_skimage_licence(photo: Photo, fetchers_src: str) -> tuple[str, str, str]:
    """(licence, copyright, detail) from the docstring of ``skimage.data.<photo.name>``.

    The docstring must contain the phrases of :data:`_SKIMAGE_PHRASES` for the reviewed licence.
    """
    fn = photo.name
    tree = ast.parse(fetchers_src)
    doc = next((ast.get_docstring(n) or "" for n in tree.body
                if isinstance(n, ast.FunctionDef) and n.name == fn), None)
    if doc is None:
        raise LicenceMismatchError(f"scikit-image: no function {fn} in skimage/data/_fetchers.py")
    for phrase in _SKIMAGE_PHRASES[photo.licence]:
        if phrase.lower() not in doc.lower():
            raise LicenceMismatchError(f"scikit-image: {fn} docstring no longer says {phrase!r}")
    lines = [ln.strip() for ln in doc.splitlines()
             if any(k in ln.lower() for k in ("cc0", "public domain", "copyright", "courtesy"))]
    holder = photo.note.split("; ", 1)[1] + ": " + " ".join(lines)
    return photo.licence, holder, f"docstring of skimage.data.{fn} (skimage/data/_fetchers.py)"


def check_classifier_licence(src: Source, photo: Photo, metadata: str) -> tuple[str, str, str]:
    """(licence, copyright, detail) from a wheel's ``METADATA``: the licence classifier of
    :data:`_CLASSIFIERS` for the reviewed licence must be there; the holder is its ``Author-email``."""
    wanted = _CLASSIFIERS.get(photo.licence)
    lines = [ln.strip() for ln in metadata.splitlines()]
    if wanted is None or wanted not in lines:
        raise LicenceMismatchError(
            f"{src.package}: {src.licence_file} no longer has the classifier of {photo.licence!r}")
    author = next((ln.split(":", 1)[1].strip() for ln in lines if ln.startswith("Author-email:")), "")
    holder = f"{author} (package author); {photo.note}" if photo.note else author
    return photo.licence, holder, f"wheel metadata {src.licence_file}: {wanted}"


def check_licence(src: Source, photo: Photo, lic_text: str) -> tuple[str, str, str]:
    """(licence, copyright, detail) of `photo`, checked against the source's licence statement."""
    if src.kind == "deb":
        return check_deb_licence(src, photo, lic_text)
    if posixpath.basename(src.licence_file) == "METADATA":
        return check_classifier_licence(src, photo, lic_text)
    return check_skimage_licence(photo, lic_text)
