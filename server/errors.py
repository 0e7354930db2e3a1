"""Domain errors raised by the service layer; the app maps them to HTTP statuses (404, 409, 422)."""

from __future__ import annotations


class ServiceError(Exception):
    """Base of the errors a client's request can cause."""

    status_code = 400


class NotFoundError(ServiceError):
    """An id that names nothing (HTTP 404)."""

    status_code = 404

    def __init__(self, what: str, ident: object) -> None:
        super().__init__(f"{what} {ident!r} not found")
        self.what = what
        self.ident = ident


class ConflictError(ServiceError):
    """The request clashes with what is stored, e.g. a duplicate name (HTTP 409)."""

    status_code = 409


class InvalidInputError(ServiceError):
    """Input that parses but is wrong for this project (HTTP 422), naming the offending field.

    Args:
        loc: the path to the field, as FastAPI reports it (e.g. ``("body", "s")``, ``("line", 3, "a")``).
        message: what is wrong with it.
    """

    status_code = 422

    def __init__(self, loc: tuple[str | int, ...], message: str) -> None:
        super().__init__(f"{'.'.join(map(str, loc))}: {message}")
        self.loc = loc
        self.message = message

    def detail(self) -> list[dict]:
        """The error in FastAPI's 422 ``detail`` format."""
        return [{"loc": list(self.loc), "msg": self.message, "type": "value_error"}]
