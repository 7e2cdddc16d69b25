"""/docs and /redoc work on a machine without internet: every script, style sheet and
icon the pages reference is served by the gateway itself."""

from __future__ import annotations

import re
from html.parser import HTMLParser
from urllib.parse import urlsplit

import pytest

pytestmark = pytest.mark.timeout(60)


class _Refs(HTMLParser):
    def __init__(self):
        super().__init__()
        self.refs: list[str] = []

    def handle_starttag(self, tag, attrs):
        for name, value in attrs:
            if name in ("src", "href", "spec-url") and value:
                self.refs.append(value)


def references(html: str) -> list[str]:
    parser = _Refs()
    parser.feed(html)
    # the schema URL handed to the Swagger UI script
    parser.refs += re.findall(r"""url:\s*['"]([^'"]+)['"]""", html)
    return parser.refs


@pytest.mark.parametrize("page, scripts", [("/docs", 1), ("/redoc", 1)])
def test_every_asset_of_the_docs_pages_comes_from_the_gateway(client, page, scripts):
    r = client.get(page)
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    refs = references(r.text)
    js = [u for u in refs if u.endswith(".js")]
    assert len(js) >= scripts, refs
    assert "/openapi.json" in refs
    for url in refs:
        parts = urlsplit(url)
        assert not parts.scheme and not parts.netloc, f"{page} loads {url} from elsewhere"
        asset = client.get(url)
        assert asset.status_code == 200, (url, asset.status_code)
        assert len(asset.content) > 0, url
    for url in js:  # the real bundles, not placeholders
        body = client.get(url).text
        assert len(body) > 100_000 and ("SwaggerUIBundle" in body or "Redoc" in body), url


def test_the_page_text_has_no_remote_address(client):
    for page in ("/docs", "/redoc", "/docs/oauth2-redirect"):
        text = client.get(page).text
        assert "http://" not in text and "https://" not in text, page
