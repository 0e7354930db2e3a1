"""Headers of file downloads: a ``Content-Disposition`` that carries any file name safely.

A name a user typed (a project's, say) may hold characters outside Latin-1, quotes, backslashes or
control characters; put in a header as they are, they either fail to encode (an HTTP 500) or change
the header's meaning. :func:`content_disposition` writes RFC 6266's two forms: ``filename="..."``, an
ASCII fallback for old clients, and ``filename*=UTF-8''...``, the exact name percent-encoded (RFC 8187,
formerly RFC 5987), which every current browser and HTTP library prefers.
"""

from __future__ import annotations

import re
import unicodedata
from urllib.parse import quote

_UNSAFE_IN_FALLBACK = re.compile(r'[^A-Za-z0-9!#$&+\-.^_`|~ ()\[\]{},;=@]')
_ATTR_CHARS = "!#$&+-.^_`|~"  # RFC 8187 attr-char beyond ALPHA / DIGIT: these stay unescaped


def ascii_fallback(filename: str) -> str:
    """``filename`` reduced to printable ASCII for the plain ``filename=`` parameter: accents dropped
    (``Ü`` -> ``U``), anything else outside a safe set (quotes, backslashes, control characters,
    other scripts) replaced by ``_``."""
    decomposed = unicodedata.normalize("NFKD", filename)
    stripped = "".join(ch for ch in decomposed if not unicodedata.combining(ch))
    return _UNSAFE_IN_FALLBACK.sub("_", stripped) or "download"


def content_disposition(filename: str, disposition: str = "attachment") -> str:
    """The ``Content-Disposition`` value offering ``filename`` to save as (RFC 6266, RFC 8187).

    Args:
        filename: the file name to offer, any Unicode text; slashes and backslashes become ``_``.
        disposition: ``attachment`` (save) or ``inline`` (show).

    Returns:
        e.g. ``attachment; filename="Uberwachung __ _-labelled.csv";
        filename*=UTF-8''%C3%9Cberwachung%20%E7%9B%A3%E7%9D%A3%20%E2%98%83-labelled.csv`` — pure ASCII.
    """
    filename = filename.replace("/", "_").replace("\\", "_")  # a name, never a path (RFC 6266, 4.3)
    encoded = quote(filename, safe=_ATTR_CHARS, encoding="utf-8")
    return f"{disposition}; filename=\"{ascii_fallback(filename)}\"; filename*=UTF-8''{encoded}"
