"""Downloads named after what a user typed: the Content-Disposition of RFC 6266 / RFC 8187."""

import re
from urllib.parse import unquote

import pytest

from server.api.downloads import ascii_fallback, content_disposition

NAME = "Überwachung 監督 ☃"


def _offered_name(header: str) -> str:
    """The name a current client saves as: the ``filename*`` parameter, percent-decoded."""
    found = re.fullmatch(r"attachment; filename=\"([ -~]*)\"; filename\*=UTF-8''([!-~]+)", header)
    assert found, header
    assert '"' not in found.group(1) and "\\" not in found.group(1)
    return unquote(found.group(2), encoding="utf-8", errors="strict")


@pytest.mark.parametrize(
    "name",
    [NAME, "plain.csv", 'quote"marks".jsonl', "line\r\nSet-Cookie: x=1.npz", "%41 percent.csv", "tab\there"],
)
def test_the_header_is_ascii_and_carries_the_exact_name(name):
    header = content_disposition(name)
    header.encode("ascii")  # a header must be Latin-1 at most; this one is plain ASCII
    assert "\r" not in header and "\n" not in header
    assert _offered_name(header) == name


def test_path_separators_never_reach_the_name():
    assert _offered_name(content_disposition("../../etc/passwd")) == ".._.._etc_passwd"
    assert _offered_name(content_disposition("a\\b.csv")) == "a_b.csv"


def test_ascii_fallback_keeps_what_it_can():
    assert ascii_fallback(NAME + ".csv") == "Uberwachung __ _.csv"
    assert ascii_fallback("監督") == "__"
    assert ascii_fallback("") == "download"


@pytest.mark.parametrize("fmt", ["jsonl", "csv", "npz"])
def test_export_of_a_project_named_outside_latin1(api, fmt):
    project = api.create_project(name=NAME)
    response = api.get(f"/api/projects/{project['id']}/export", who="researcher", params={"format": fmt})
    assert response.status_code == 200, response.text
    assert _offered_name(response.headers["content-disposition"]) == f"{NAME}-labelled.{fmt}"


def test_export_of_a_project_whose_name_would_inject_a_header(api):
    project = api.create_project(name='evil"\r\nX-Injected: yes')
    response = api.get(f"/api/projects/{project['id']}/export", who="researcher", params={"format": "csv"})
    assert response.status_code == 200, response.text
    assert "x-injected" not in response.headers
    assert _offered_name(response.headers["content-disposition"]) == 'evil"\r\nX-Injected: yes-labelled.csv'
