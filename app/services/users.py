"""Accounts, logins and personal API tokens."""

from __future__ import annotations

from sqlmodel import Session, col, select

from app.errors import Conflict, InvalidInput, NotAuthenticated, NotFound, PermissionDenied
from app.models import ApiToken, Role, User
from app.models.user import UserCreate
from app.security import (
    dummy_password_hash,
    generate_api_token,
    hash_api_token,
    hash_password,
    password_needs_rehash,
    verify_password,
)
from app.services.audit import record_event, snapshot
from hcbench_wire.clock import utcnow

BAD_LOGIN = "Wrong username or password."


def get_user_by_username(session: Session, username: str) -> User | None:
    return session.exec(select(User).where(User.username == username)).first()


def create_user(session: Session, *, user_create: UserCreate, actor: User | None = None) -> User:
    if get_user_by_username(session, user_create.username) is not None:
        raise Conflict(f"A user named {user_create.username!r} already exists; pick another name.")
    user = User(
        username=user_create.username,
        full_name=user_create.full_name,
        role=Role(user_create.role),
        password_hash=hash_password(user_create.password),
    )
    session.add(user)
    session.flush()
    record_event(
        session,
        actor=actor,
        action="user.create",
        entity_type="user",
        entity_id=user.id,
        after=snapshot(user),
    )
    session.commit()
    return user


def set_password(session: Session, *, user: User, password: str, actor: User | None) -> User:
    if len(password) < 10:
        raise InvalidInput("The password must have at least 10 characters.")
    user.password_hash = hash_password(password)
    user.session_version += 1  # signs out every browser that used the old password
    session.add(user)
    record_event(
        session, actor=actor, action="user.set_password", entity_type="user", entity_id=user.id
    )
    session.commit()
    return user


def authenticate(session: Session, *, username: str, password: str) -> User:
    """The active user with these credentials, or NotAuthenticated (same message either way)."""
    user = get_user_by_username(session, username)
    if user is None:
        verify_password(dummy_password_hash(), password)
        raise NotAuthenticated(BAD_LOGIN)
    if not verify_password(user.password_hash, password):
        raise NotAuthenticated(BAD_LOGIN)
    if not user.is_active:
        raise NotAuthenticated("This account is deactivated; ask an administrator.")
    if password_needs_rehash(user.password_hash):
        user.password_hash = hash_password(password)
    user.last_login_at = utcnow()
    session.add(user)
    record_event(session, actor=user, action="user.login", entity_type="user", entity_id=user.id)
    session.commit()
    return user


def end_all_sessions(session: Session, *, user: User) -> None:
    """Invalidate every login cookie of this user (logout)."""
    user.session_version += 1
    session.add(user)
    record_event(session, actor=user, action="user.logout", entity_type="user", entity_id=user.id)
    session.commit()


def create_api_token(session: Session, *, user: User, name: str) -> tuple[ApiToken, str]:
    """A new personal token; the secret is returned once and only its hash is kept."""
    secret = generate_api_token()
    token = ApiToken(
        user_id=user.id, name=name, prefix=secret[:10], token_hash=hash_api_token(secret)
    )
    session.add(token)
    session.flush()
    record_event(
        session,
        actor=user,
        action="token.create",
        entity_type="api_token",
        entity_id=token.id,
        after={"name": name, "prefix": token.prefix, "user_id": user.id},
    )
    session.commit()
    return token, secret


def list_api_tokens(session: Session, *, user: User) -> list[ApiToken]:
    query = select(ApiToken).where(ApiToken.user_id == user.id).order_by(col(ApiToken.id))
    return list(session.exec(query))


def revoke_api_token(session: Session, *, user: User, token_id: int) -> ApiToken:
    token = session.get(ApiToken, token_id)
    if token is None:
        raise NotFound(f"No API token with id {token_id}.")
    if token.user_id != user.id and user.role != Role.admin:
        raise PermissionDenied("You can revoke only your own tokens.")
    if token.revoked_at is None:
        token.revoked_at = utcnow()
        session.add(token)
        record_event(
            session,
            actor=user,
            action="token.revoke",
            entity_type="api_token",
            entity_id=token.id,
            before={"revoked_at": None},
            after={"revoked_at": token.revoked_at.isoformat()},
        )
        session.commit()
    return token


def user_for_api_token(session: Session, secret: str) -> User:
    """The owner of a valid, unrevoked token, or NotAuthenticated saying why."""
    token = session.exec(
        select(ApiToken).where(ApiToken.token_hash == hash_api_token(secret))
    ).first()
    if token is None:
        raise NotAuthenticated("Unknown API token; create one on your account page.")
    if token.revoked_at is not None:
        raise NotAuthenticated("This API token was revoked; create a new one.")
    user = session.get(User, token.user_id)
    if user is None or not user.is_active:
        raise NotAuthenticated("The account owning this API token is deactivated.")
    now = utcnow()
    # Record use at most once a minute: a script pulling exports should not write every call.
    if token.last_used_at is None or (now - token.last_used_at).total_seconds() > 60:
        token.last_used_at = now
        session.add(token)
        session.commit()
    return user


def ensure_admin(session: Session) -> tuple[User, str] | None:
    """Create the first admin with a generated password if no admin exists yet.

    Returns the user and the password (to print once), or None when an admin exists.
    """
    from app.security import generate_password

    if session.exec(select(User).where(User.role == Role.admin)).first() is not None:
        return None
    username = "admin"
    if get_user_by_username(session, username) is not None:
        username = "hcbench-admin"
    password = generate_password()
    user = create_user(
        session,
        user_create=UserCreate(username=username, role=Role.admin, password=password),
    )
    return user, password
