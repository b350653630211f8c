"""Accounts in Chromium: the admin's accounts page (create with a one-time password, change a
role, disable, re-enable, reset a password, the last admin refused), the first sign-in that
must choose a password, and everyone's own API tokens and password on /account.

One server for the module; each test signs in with accounts of its own (a viewer manages
their own tokens), so the tests need no order.
"""

from __future__ import annotations

import re
from typing import Any

import httpx
import pytest
from playwright.sync_api import expect

from tests.browser.conftest import (
    LiveServer,
    create_users,
    new_page,
    no_horizontal_scroll,
    sign_in,
    submit_sign_in,
)
from tests.support.server import server_client

pytestmark = [pytest.mark.browser, pytest.mark.slow]

#: Generous: the machine runs other suites at the same time.
SLOW_MS = 30_000
USERNAME = "erika"
ERIKA_PASSWORD = "erika's own password"
TOKEN_USER = "tobias"
TOKEN_PASSWORD = "tobias's own password"


def open_accounts(page: Any, server: LiveServer) -> None:
    page.get_by_test_id("nav-accounts").click()
    page.wait_for_url(f"{server.url}/admin/accounts")
    expect(page.locator("#accounts[data-loaded='1']")).to_be_attached()


def account_row(page: Any, username: str) -> Any:
    return page.locator(f'tr[data-testid="account-row"][data-username="{username}"]')


def one_time_password(page: Any) -> str:
    expect(page.get_by_test_id("one-time-password")).to_be_visible()
    secret = page.get_by_test_id("one-time-secret").inner_text().strip()
    assert len(secret) >= 16
    return secret


def choose_password(page: Any, new: str, repeat: str) -> None:
    page.get_by_label("New password", exact=True).fill(new)
    page.get_by_label("New password again").fill(repeat)
    page.get_by_role("button", name="Save and continue").click()


def test_admin_manages_an_account_through_its_whole_life(  # type: ignore[no-untyped-def]
    browser, server: LiveServer, api: httpx.Client
) -> None:
    admin_context, admin = new_page(browser)
    sign_in(admin, server)
    open_accounts(admin, server)
    assert no_horizontal_scroll(admin)

    # Create an experimenter with a generated one-time password: shown once.
    form = admin.locator("#create-account")
    form.get_by_label("Username").fill(USERNAME)
    form.get_by_label("Full name").fill("Erika Mustermann")
    expect(form.get_by_label("Role")).to_have_value("experimenter")
    expect(form.get_by_label("Generate a one-time password")).to_be_checked()
    form.get_by_role("button", name="Create account").click()
    first_secret = one_time_password(admin)
    row = account_row(admin, USERNAME)
    expect(row).to_contain_text("Erika Mustermann")
    expect(row).to_contain_text("one-time password")
    expect(row).to_contain_text("never")
    admin.reload()
    expect(admin.locator("#accounts[data-loaded='1']")).to_be_attached()
    expect(admin.get_by_test_id("one-time-password")).to_be_hidden()
    assert first_secret not in admin.content()

    # Refusals in words: a taken name, a short chosen password.
    form.get_by_label("Username").fill(USERNAME)
    form.get_by_role("button", name="Create account").click()
    expect(form.locator('[data-error-for="username"]')).to_contain_text("already exists")
    form.get_by_label("Username").fill("shorty")
    form.get_by_label("Generate a one-time password").uncheck()
    form.get_by_label("Initial password").fill("short")
    form.get_by_role("button", name="Create account").click()
    expect(form.locator('[data-error-for="password"]')).to_contain_text("10 characters")
    assert "shorty" not in {u["username"] for u in api.get("/api/users").json()}

    # Erika signs in with it and must choose her own password before any page.
    erika_context, erika = new_page(browser)
    submit_sign_in(erika, server, USERNAME, first_secret)
    erika.wait_for_url(re.compile(r"/password-change"))
    erika.goto(f"{server.url}/account")
    erika.wait_for_url(re.compile(r"/password-change\?next=/account"))
    assert no_horizontal_scroll(erika)
    choose_password(erika, ERIKA_PASSWORD, ERIKA_PASSWORD + "!")
    expect(erika.get_by_test_id("password-change-error")).to_contain_text("differ")
    choose_password(erika, first_secret, first_secret)
    expect(erika.get_by_test_id("password-change-error")).to_contain_text("password you have now")
    erika.goto(f"{server.url}/password-change?next=/")
    choose_password(erika, ERIKA_PASSWORD, ERIKA_PASSWORD)
    erika.wait_for_url(f"{server.url}/")
    expect(erika.get_by_test_id("study-list")).to_be_visible()
    expect(erika.get_by_test_id("nav-accounts")).to_have_count(0)

    # A lower role opening the accounts page gets the 403 page.
    erika.goto(f"{server.url}/admin/accounts")
    expect(erika.locator("h1")).to_have_text("403")
    expect(erika.get_by_role("alert")).to_contain_text("needs the admin role")
    erika.goto(f"{server.url}/")

    # The admin sees her first sign-in, and changes her role.
    admin.reload()
    row = account_row(admin, USERNAME)
    expect(row).not_to_contain_text("never")
    expect(row).not_to_contain_text("one-time password")
    with admin.expect_response(lambda r: r.request.method == "PATCH") as patched:
        row.get_by_label(f"Role of {USERNAME}").select_option("viewer")
    assert patched.value.status == 200
    expect(account_row(admin, USERNAME).get_by_label(f"Role of {USERNAME}")).to_have_value("viewer")
    erika_row = next(u for u in api.get("/api/users").json() if u["username"] == USERNAME)
    assert erika_row["role"] == "viewer"

    # Disabled: her open page is signed out at its next navigation, and sign-in is refused.
    account_row(admin, USERNAME).get_by_role("button", name="Disable").click()
    expect(account_row(admin, USERNAME).locator(".account-status")).to_have_text("disabled")
    erika.locator(".topnav").get_by_role("link", name="Studies", exact=True).click()
    erika.wait_for_url(re.compile(r"/login\?next=/"))
    submit_sign_in(erika, server, USERNAME, ERIKA_PASSWORD)
    expect(erika.get_by_role("alert")).to_have_text(
        "This account is deactivated; ask an administrator."
    )

    # Re-enabled: she signs in again.
    account_row(admin, USERNAME).get_by_role("button", name="Re-enable").click()
    expect(account_row(admin, USERNAME).locator(".account-status")).to_have_text("active")
    submit_sign_in(erika, server, USERNAME, ERIKA_PASSWORD)
    erika.wait_for_url(f"{server.url}/")

    # Reset: a new one-time password, shown once; her browser is signed out.
    admin.once("dialog", lambda dialog: dialog.accept())
    account_row(admin, USERNAME).get_by_role("button", name="Reset password").click()
    second_secret = one_time_password(admin)
    assert second_secret != first_secret
    expect(account_row(admin, USERNAME)).to_contain_text("one-time password")
    erika.reload()
    erika.wait_for_url(re.compile(r"/login"))
    submit_sign_in(erika, server, USERNAME, second_secret)
    erika.wait_for_url(re.compile(r"/password-change"))
    choose_password(erika, ERIKA_PASSWORD + " 2", ERIKA_PASSWORD + " 2")
    erika.wait_for_url(f"{server.url}/")

    # The last admin cannot demote themselves; the page says why and keeps the role.
    me = account_row(admin, server.admin_username)
    expect(me).to_contain_text("(you)")
    me.get_by_label(f"Role of {server.admin_username}").select_option("experimenter")
    expect(me.get_by_role("alert")).to_contain_text("last active admin")
    expect(me.get_by_label(f"Role of {server.admin_username}")).to_have_value("admin")
    assert api.get("/api/me").json()["role"] == "admin"

    assert admin.errors == [] and erika.errors == []
    erika_context.close()
    admin_context.close()


def test_a_user_creates_uses_and_revokes_a_token_and_changes_their_password(  # type: ignore[no-untyped-def]
    browser, server: LiveServer, api: httpx.Client
) -> None:
    create_users(api, {TOKEN_USER: "viewer"}, TOKEN_PASSWORD)
    context, page = new_page(browser)
    submit_sign_in(page, server, TOKEN_USER, TOKEN_PASSWORD)
    page.wait_for_url(f"{server.url}/")
    page.get_by_role("link", name=re.compile(TOKEN_USER)).click()
    page.wait_for_url(f"{server.url}/account")
    assert no_horizontal_scroll(page), "/account scrolls sideways at 1366x768"

    page.get_by_label("Token name").fill("laptop analysis")
    page.get_by_role("button", name="Create token").click()
    secret = page.get_by_test_id("new-token").inner_text().strip()
    assert secret.startswith("hcb_")
    row = page.locator("tr", has_text="laptop analysis")
    expect(row.locator("td").nth(3)).to_have_text("—")  # never used yet

    with server_client(server.url, timeout=SLOW_MS / 1000) as script:
        headers = {"Authorization": f"Bearer {secret}"}
        assert script.get("/api/me", headers=headers).json()["username"] == TOKEN_USER
        page.goto(f"{server.url}/account")
        assert secret not in page.content()
        expect(row.locator("td").nth(3)).to_have_text(re.compile(r"\d{4}-\d\d-\d\d \d\d:\d\d"))
        row.get_by_role("button", name="Revoke").click()
        expect(row).to_contain_text("revoked")
        refused = script.get("/api/me", headers=headers)
        assert refused.status_code == 401 and "revoked" in refused.json()["detail"]

    # Their own password, with the current one.
    page.get_by_label("Current password").fill("not the password at all")
    page.get_by_label("New password", exact=True).fill("tobias's new password")
    page.get_by_label("New password again").fill("tobias's new password")
    page.get_by_role("button", name="Change password").click()
    expect(page.get_by_test_id("password-error")).to_have_text(
        "The current password is wrong; nothing changed."
    )
    page.get_by_label("Current password").fill(TOKEN_PASSWORD)
    page.get_by_label("New password", exact=True).fill("tobias's new password")
    page.get_by_label("New password again").fill("tobias's new password")
    page.get_by_role("button", name="Change password").click()
    expect(page.get_by_test_id("password-changed")).to_be_visible()
    page.goto(f"{server.url}/")  # still signed in
    expect(page.get_by_test_id("study-list")).to_be_visible()
    assert page.errors == []
    context.close()


def test_the_account_pages_fit_a_1920x1080_screen(browser, server: LiveServer) -> None:  # type: ignore[no-untyped-def]
    context, page = new_page(browser, 1920, 1080)
    sign_in(page, server)
    for path in ("/admin/accounts", "/account"):
        page.goto(f"{server.url}{path}")
        expect(page.locator("h1")).to_be_visible()
        if path == "/admin/accounts":
            expect(page.locator("#accounts[data-loaded='1']")).to_be_attached()
        assert no_horizontal_scroll(page), f"{path} scrolls sideways at 1920x1080"
    assert page.errors == []
    context.close()
