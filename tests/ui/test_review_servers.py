"""The review dashboards' command line, address and refusals (the browser test starts one)."""

from __future__ import annotations

import pytest

from dr_core.exceptions import DRError
from ui.review_servers import open_for_review, review_argv, review_url


def test_a_review_dashboard_keeps_the_settings_and_drops_this_ones_library_ports_and_login():
    argv = ["--library", "/a", "--port=7000", "--planner", "expert", "--viser-port", "0", "--share"]
    argv += ["--auth", "u:p", "--public-url=http://x", "--data-root", "/data", "--encoder", "none"]
    assert review_argv(argv) == ["--planner", "expert", "--data-root", "/data", "--encoder", "none"]


@pytest.mark.parametrize(
    "host, url",
    [
        ("127.0.0.1:7860", "http://127.0.0.1:7999/"),
        ("lab-box:7860", "http://lab-box:7999/"),
        ("lab-box", "http://lab-box:7999/"),
        ("[::1]:7860", "http://[::1]:7999/"),
        ("", "http://127.0.0.1:7999/"),
    ],
)
def test_the_link_uses_the_host_the_browser_reached(host, url):
    assert review_url(7999, host) == url


def test_a_folder_that_holds_no_library_is_refused_with_what_to_do(tmp_path):
    with pytest.raises(DRError, match="no library at .*import into it first"):
        open_for_review(None, str(tmp_path))
    with pytest.raises(DRError, match="give the library folder to open"):
        open_for_review(None, "  ")
