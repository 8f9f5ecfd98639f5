"""The researcher's login: a hashed password, cookie sessions with a CSRF token, or HTTP Basic.

The password is kept only as a salted scrypt hash (given as ``admin_password_hash``, or hashed
from ``admin_password`` at start-up) and checked in constant time. A login gives two cookies:
``e3t_admin`` (the opaque session id; HttpOnly, SameSite=Strict) and ``e3t_csrf`` (readable by
the page, for the double-submit header ``X-CSRF-Token``). A state-changing request authorised by
the cookie must carry that header, or an ``Origin`` that is the server's own; any request whose
``Origin`` is another site's is refused, whatever its credentials. HTTP Basic (command line, bots)
needs no CSRF token: browsers never send it on their own, since the server never asks for it.
Failed logins are throttled per client address (``LoginThrottle``): guessing the password from one
address is slow, and a flood of wrong guesses is refused before scrypt runs.
"""

from __future__ import annotations

import base64
import binascii
import hashlib
import hmac
import math
import secrets
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Annotated

from fastapi import Depends, HTTPException, Request, Response, status

SESSION_COOKIE = "e3t_admin"
CSRF_COOKIE = "e3t_csrf"
CSRF_HEADER = "X-CSRF-Token"
SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
_SCRYPT = {"n": 2**14, "r": 8, "p": 1}
LOGIN_FAILURES_LIMIT = 10
LOGIN_WINDOW_S = 300.0


def hash_password(password: str, *, salt: bytes | None = None) -> str:
    """``scrypt$n$r$p$salt$hash`` (base64), for ``E3T_ADMIN_PASSWORD_HASH``."""
    salt = secrets.token_bytes(16) if salt is None else salt
    digest = hashlib.scrypt(password.encode(), salt=salt, dklen=32, **_SCRYPT)
    b64 = base64.urlsafe_b64encode
    return f"scrypt${_SCRYPT['n']}${_SCRYPT['r']}${_SCRYPT['p']}${b64(salt).decode()}${b64(digest).decode()}"


def verify_password(password: str, stored: str) -> bool:
    """Whether ``password`` matches a ``hash_password`` string; constant time in the digest comparison."""
    try:
        scheme, n, r, p, salt, digest = stored.split("$")
        if scheme != "scrypt":
            return False
        expected = base64.urlsafe_b64decode(digest)
        actual = hashlib.scrypt(password.encode(), salt=base64.urlsafe_b64decode(salt), n=int(n), r=int(r),
                                p=int(p), dklen=len(expected))
    except (ValueError, binascii.Error):
        return False
    return hmac.compare_digest(actual, expected)


def check_password_hash(stored: str) -> None:
    """Refuse a malformed ``admin_password_hash`` at start-up rather than at the first login."""
    parts = stored.split("$")
    if len(parts) != 6 or parts[0] != "scrypt" or not all(x.isdigit() for x in parts[1:4]):
        raise ValueError("admin_password_hash must be 'scrypt$n$r$p$salt$hash' (make one with "
                         "`e3t-study hash-password`)")


class LoginThrottle:
    """Wrong logins per client address: after ``limit`` of them within ``window_s``, that address is refused
    (429, without checking the password) until the oldest leaves the window. A right login clears it.

    Behind a reverse proxy every client has the proxy's address: run uvicorn with ``--proxy-headers``
    (and ``--forwarded-allow-ips``) so that one guesser does not lock the researcher out too.
    """

    def __init__(self, *, limit: int = LOGIN_FAILURES_LIMIT, window_s: float = LOGIN_WINDOW_S,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.limit, self.window_s, self._clock = limit, window_s, clock
        self._failures: dict[str, list[float]] = {}
        self._lock = threading.Lock()

    def retry_after(self, client: str) -> float:
        """Seconds until ``client`` may try again (0: now)."""
        with self._lock:
            recent = self._recent(client)
            return 0.0 if len(recent) < self.limit else recent[0] + self.window_s - self._clock()

    def failed(self, client: str) -> None:
        with self._lock:
            if len(self._failures) > 10_000:  # bounded memory under a spray from many addresses
                self._failures = {c: f for c in list(self._failures) if (f := self._recent(c))}
            self._failures[client] = [*self._recent(client), self._clock()]

    def succeeded(self, client: str) -> None:
        with self._lock:
            self._failures.pop(client, None)

    def _recent(self, client: str) -> list[float]:
        since = self._clock() - self.window_s
        return [t for t in self._failures.get(client, ()) if t > since]


@dataclass
class AdminSession:
    username: str
    csrf_token: str
    expires: float


class AdminAuth:
    """The admin credentials (hashed) and the live login sessions (in memory: a restart logs out)."""

    def __init__(self, *, username: str, password_hash: str, session_s: float, secure_cookies: bool) -> None:
        check_password_hash(password_hash)
        self.username = username
        self._hash = password_hash
        self._session_s = session_s
        self.secure_cookies = secure_cookies
        self._sessions: dict[str, AdminSession] = {}
        self._lock = threading.Lock()
        self.throttle = LoginThrottle()

    def check(self, username: str, password: str, *, client: str | None = None) -> bool:
        """Whether these are the admin's credentials. With ``client`` (the request's address) wrong tries
        count towards its throttle, and a throttled client gets 429 before the password is checked."""
        if client is not None and (wait := self.throttle.retry_after(client)) > 0:
            raise HTTPException(status.HTTP_429_TOO_MANY_REQUESTS,
                                f"too many wrong logins from this address; try again in {math.ceil(wait)} s",
                                headers={"Retry-After": str(math.ceil(wait))})
        user_ok = hmac.compare_digest(username.encode(), self.username.encode())
        password_ok = verify_password(password, self._hash)  # always run: no timing hint about the user name
        if client is not None:
            (self.throttle.succeeded if user_ok and password_ok else self.throttle.failed)(client)
        return user_ok and password_ok

    def open_session(self) -> tuple[str, AdminSession]:
        session_id = secrets.token_urlsafe(32)
        session = AdminSession(username=self.username, csrf_token=secrets.token_urlsafe(32),
                               expires=time.time() + self._session_s)
        with self._lock:
            now = time.time()
            self._sessions = {k: v for k, v in self._sessions.items() if v.expires > now}
            self._sessions[session_id] = session
        return session_id, session

    def session(self, session_id: str | None) -> AdminSession | None:
        if not session_id:
            return None
        with self._lock:
            found = self._sessions.get(session_id)
        if found is None or found.expires <= time.time():
            return None
        return found

    def close_session(self, session_id: str | None) -> None:
        if session_id:
            with self._lock:
                self._sessions.pop(session_id, None)

    def set_cookies(self, response: Response, session_id: str, session: AdminSession) -> None:
        max_age = int(self._session_s)
        response.set_cookie(SESSION_COOKIE, session_id, max_age=max_age, path="/", httponly=True,
                            samesite="strict", secure=self.secure_cookies)
        response.set_cookie(CSRF_COOKIE, session.csrf_token, max_age=max_age, path="/", httponly=False,
                            samesite="strict", secure=self.secure_cookies)

    def clear_cookies(self, response: Response) -> None:
        for name in (SESSION_COOKIE, CSRF_COOKIE):
            response.delete_cookie(name, path="/", samesite="strict", secure=self.secure_cookies)


def get_admin_auth(request: Request) -> AdminAuth:
    return request.app.state.admin_auth


AdminAuthDep = Annotated[AdminAuth, Depends(get_admin_auth)]


def refuse_foreign_origin(request: Request) -> None:
    """A state-changing request from another site's page is refused (403), whatever it carries."""
    if request.method in SAFE_METHODS:
        return
    origin = request.headers.get("origin")
    if origin is not None and not _same_origin(request, origin):
        raise HTTPException(status.HTTP_403_FORBIDDEN, f"cross-site request refused (Origin {origin[:100]})")


def _same_origin(request: Request, origin: str) -> bool:
    host = request.headers.get("host", "")
    return origin in (f"http://{host}", f"https://{host}")


def client_address(request: Request) -> str:
    return request.client.host if request.client is not None else "unknown"


def _basic(request: Request) -> tuple[str, str] | None:
    header = request.headers.get("authorization", "")
    scheme, _, value = header.partition(" ")
    if scheme.lower() != "basic" or not value:
        return None
    try:
        username, sep, password = base64.b64decode(value, validate=True).decode().partition(":")
    except (ValueError, UnicodeDecodeError):
        return None
    return (username, password) if sep else None


def admin_user(request: Request) -> str | None:
    """The logged-in admin for this request (cookie + CSRF rules, or HTTP Basic), or None."""
    auth: AdminAuth = request.app.state.admin_auth
    refuse_foreign_origin(request)
    session = auth.session(request.cookies.get(SESSION_COOKIE))
    if session is not None:
        if request.method not in SAFE_METHODS:
            token = request.headers.get(CSRF_HEADER, "")
            token_ok = bool(token) and hmac.compare_digest(token.encode(), session.csrf_token.encode())
            origin = request.headers.get("origin")
            if not (token_ok or (origin is not None and _same_origin(request, origin))):
                raise HTTPException(status.HTTP_403_FORBIDDEN, f"missing or wrong {CSRF_HEADER} header "
                                                               f"(log in again if this persists)")
        return session.username
    basic = _basic(request)
    if basic is not None and auth.check(*basic, client=client_address(request)):
        return basic[0]
    return None


def require_admin(request: Request) -> str:
    """The admin's user name, or 401 (no ``WWW-Authenticate``: the page shows its own login form)."""
    user = admin_user(request)
    if user is None:
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "wrong admin credentials")
    return user


AdminDep = Annotated[str, Depends(require_admin)]


def require_game_creator(request: Request) -> str | None:
    """``POST /api/games``: open with the ``open_games`` setting (demos, load tests), else the admin only."""
    if request.app.state.settings.open_games:
        return None
    return require_admin(request)


GameCreatorDep = Annotated[str | None, Depends(require_game_creator)]
