"""Two roles by bearer token: trainee and instructor.

The tokens come from ``ACV_TRAINEE_TOKEN`` / ``ACV_INSTRUCTOR_TOKEN`` (settings); when unset,
random ones are made at first start and kept in ``<data_dir>/tokens.json`` (mode 0600), so the
first run needs no set-up and the printed links stay valid across restarts.

Dependencies: ``require_any`` (trainee or instructor) and ``require_instructor``;
401 without a valid token, 403 with the trainee token on an instructor-only route.
"""
from __future__ import annotations

import json
import os
import secrets
from dataclasses import dataclass
from enum import Enum
from pathlib import Path

from fastapi import Depends, HTTPException, Query, Request, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from .settings import Settings

TOKENS_FILE = "tokens.json"


class Role(str, Enum):
    trainee = "trainee"
    instructor = "instructor"


@dataclass(frozen=True)
class Tokens:
    trainee: str
    instructor: str
    source: str = "environment"     # "environment" | "generated" | "data_dir"

    def role_of(self, token: str | None) -> Role | None:
        """The role a token grants (constant-time comparison), or None."""
        if not token:
            return None
        t = token.encode()
        if secrets.compare_digest(t, self.instructor.encode()):
            return Role.instructor
        if secrets.compare_digest(t, self.trainee.encode()):
            return Role.trainee
        return None


def new_token() -> str:
    return secrets.token_urlsafe(24)


def load_or_create_tokens(settings: Settings) -> Tokens:
    """Tokens from the settings (environment); the missing ones from the data directory,
    made and saved there if absent."""
    if settings.trainee_token and settings.instructor_token:
        if settings.trainee_token == settings.instructor_token:
            raise ValueError("ACV_TRAINEE_TOKEN and ACV_INSTRUCTOR_TOKEN must differ")
        return Tokens(settings.trainee_token, settings.instructor_token, "environment")
    path = Path(settings.data_dir) / TOKENS_FILE
    stored, source = {}, "data_dir"
    if path.exists():
        try:
            stored = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise ValueError(f"{path}: unreadable tokens file ({e}); delete it to make new tokens") from e
    if not (isinstance(stored.get("trainee"), str) and isinstance(stored.get("instructor"), str)):
        stored = {"trainee": new_token(), "instructor": new_token()}
        source = "generated"
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp")
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w") as f:
            json.dump(stored, f)
        os.replace(tmp, path)
    trainee = settings.trainee_token or stored["trainee"]
    instructor = settings.instructor_token or stored["instructor"]
    if trainee == instructor:
        raise ValueError("the trainee and instructor tokens must differ")
    return Tokens(trainee, instructor, source)


_bearer = HTTPBearer(auto_error=False, description="the trainee or the instructor token")


def current_role(request: Request,
                 cred: HTTPAuthorizationCredentials | None = Depends(_bearer)) -> Role | None:
    tokens: Tokens = request.app.state.tokens
    return tokens.role_of(cred.credentials if cred else None)


def require_any(role: Role | None = Depends(current_role)) -> Role:
    """Trainee or instructor; 401 otherwise."""
    if role is None:
        raise HTTPException(status.HTTP_401_UNAUTHORIZED,
                            "missing or invalid bearer token (Authorization: Bearer <token>)",
                            headers={"WWW-Authenticate": "Bearer"})
    return role


def require_instructor(role: Role = Depends(require_any)) -> Role:
    """Instructor only; 401 without a valid token, 403 with the trainee token."""
    if role is not Role.instructor:
        raise HTTPException(status.HTTP_403_FORBIDDEN, "this action needs the instructor token")
    return role


def optional_role(request: Request, cred: HTTPAuthorizationCredentials | None = Depends(_bearer),
                  token: str | None = Query(None, max_length=200,
                                            description="the token, for clients that cannot set headers "
                                                        "(EventSource, <img>, links)")) -> Role | None:
    """The role of the bearer token or of ``?token=``, or None (the handler decides)."""
    return request.app.state.tokens.role_of(cred.credentials if cred else token)


def require_reader(role: Role | None = Depends(optional_role)) -> Role:
    """Any role, by bearer token or ``?token=``; 401 otherwise."""
    if role is None:
        raise HTTPException(status.HTTP_401_UNAUTHORIZED,
                            "missing or invalid token (Authorization: Bearer <token> or ?token=)",
                            headers={"WWW-Authenticate": "Bearer"})
    return role
