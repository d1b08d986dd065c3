"""URLs as they may be shown: credentials hidden.

A work store (``--storage postgresql://user:password@host/db``) or a tracking server
(``https://user:token@host``) may carry a password in its URL. Every message, log
line, MLflow param and tag shows it through :func:`masked`; the URL itself is used
only to connect.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any
from urllib.parse import unquote, urlsplit, urlunsplit

from sqlalchemy.engine import make_url

__all__ = ["masked", "masked_values", "scrub"]

HIDDEN = "***"


def masked(url: str) -> str:
    """``url`` with the password of its user info replaced by ``***`` (SQLAlchemy's
    ``render_as_string(hide_password=True)`` for database URLs; the same rule for any
    other scheme, e.g. an MLflow server's ``https://user:token@host``). Text that is not
    a URL with a password comes back as it was."""
    try:
        url_obj = make_url(url)
        if url_obj.password is not None:
            return url_obj.render_as_string(hide_password=True)
    except Exception:  # noqa: BLE001 - not a database URL (an http URI, a path): the generic rule
        pass
    try:
        parts = urlsplit(url)
    except ValueError:
        return url
    if parts.password is None:
        return url
    host = parts.netloc.rsplit("@", 1)[1]
    return urlunsplit(parts._replace(netloc=f"{parts.username}:{HIDDEN}@{host}"))


def masked_values(values: Mapping[str, Any]) -> dict[str, Any]:
    """``values`` (flat params, tags) with every string value :func:`masked`."""
    return {k: masked(v) if isinstance(v, str) else v for k, v in values.items()}


def scrub(text: str, *urls: str | None) -> str:
    """``text`` (an error from a driver or a server) with each URL's password removed,
    wherever it appears, and each URL shown masked."""
    for url in urls:
        if not url:
            continue
        text = text.replace(url, masked(url))
        try:
            password = urlsplit(url).password
        except ValueError:
            password = None
        for form in {password, unquote(password or "")} - {None, ""}:  # as written, and as a driver decodes it
            text = text.replace(form, HIDDEN)
    return text
