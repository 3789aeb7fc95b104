"""The Host and Origin rules themselves (app/api/origin_guard.py `OriginRules`), case by case."""

from __future__ import annotations

import pytest

from app.api.origin_guard import OriginRules
from app.core.config import Settings


def _rules(**values) -> OriginRules:
    return OriginRules(Settings(viser=False, **values))


@pytest.mark.parametrize("host", ["127.0.0.1:8000", "localhost:8000", "LOCALHOST", "localhost.", "[::1]:8000",
                                  "127.0.0.2", "robot.localhost:8000", "::1"])
def test_loopback_names_and_addresses_are_always_the_service(host):
    assert _rules().host_ok(host)


@pytest.mark.parametrize("host", ["evil.example", "evil.example:8000", "127.0.0.1.evil.example", "localhost.evil",
                                  "10.0.0.5:8000", "[fe80::1]:8000", "", "x:y:z"])
def test_other_hosts_are_refused_on_loopback(host):
    assert not _rules().host_ok(host)


def test_the_bound_host_and_the_allowlist_are_accepted():
    rules = _rules(host="10.0.0.5", api_token="t", allowed_hosts="robot.lab.example, Proxy.Lab.Example")
    assert rules.host_ok("10.0.0.5:8000") and rules.host_ok("robot.lab.example") and rules.host_ok("proxy.lab.example")
    assert not rules.host_ok("10.0.0.6:8000") and not rules.host_ok("evil.example")
    assert _rules(allowed_hosts="*").host_ok("anything.example")


def test_bound_to_every_interface_any_address_is_the_service_but_a_foreign_name_is_not():
    rules = _rules(host="0.0.0.0", api_token="t")
    assert rules.host_ok("192.168.1.20:8000") and rules.host_ok("[2001:db8::7]:8000")
    assert not rules.host_ok("evil.example:8000")  # a name resolving here by rebinding: refused


def test_a_request_without_host_is_not_a_browser_page():
    assert _rules().host_ok(None)


@pytest.mark.parametrize(("origin", "host", "port", "ok"), [
    ("http://127.0.0.1:8000", "127.0.0.1:8000", 8000, True),  # the page, served from here
    ("http://localhost:8000", "127.0.0.1:8000", 8000, True),  # another loopback name of the same port
    ("http://[::1]:8000", "127.0.0.1:8000", 8000, True),
    ("http://10.0.0.5:8000", "10.0.0.5:8000", 8000, True),  # same origin as the Host it names
    ("http://127.0.0.1:9000", "127.0.0.1:8000", 8000, False),  # another local server's page
    ("http://localhost", "127.0.0.1:8000", 8000, False),  # port 80, not ours
    ("http://evil.example", "127.0.0.1:8000", 8000, False),
    ("http://evil.example:8000", "127.0.0.1:8000", 8000, False),
    ("null", "127.0.0.1:8000", 8000, False),  # a sandboxed frame or a file
    ("file://", "127.0.0.1:8000", 8000, False),
    ("chrome-extension://abc", "127.0.0.1:8000", 8000, False),
    ("http://127.0.0.1", "127.0.0.1", 80, True),  # default ports on both sides
    ("https://127.0.0.1:8000", "127.0.0.1:8000", 8000, True),
])
def test_only_the_services_own_origin_is_accepted(origin, host, port, ok):
    assert _rules().origin_ok(origin, host, port) is ok


def test_the_origin_allowlist_admits_a_proxy_and_star_admits_any():
    rules = _rules(allowed_origins="https://robot.lab.example/")
    assert rules.origin_ok("https://robot.lab.example", "127.0.0.1:8000", 8000)
    assert not rules.origin_ok("https://robot.lab.example.evil", "127.0.0.1:8000", 8000)
    assert _rules(allowed_origins="*").origin_ok("http://evil.example", "127.0.0.1:8000", 8000)
