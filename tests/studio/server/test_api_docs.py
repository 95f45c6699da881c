"""The API reference is served from the package: /api/docs needs no internet."""

from __future__ import annotations

import re


def test_the_docs_page_loads_swagger_ui_from_the_server_itself(studio_api):
    page = studio_api.get("/api/docs")
    assert page.status_code == 200
    sources = re.findall(r'(?:src|href)="([^"]+)"', page.text) + re.findall(r"url: '([^']+)'", page.text)
    assert sources and all(s.startswith("/") for s in sources), sources  # nothing from a CDN
    for asset in ("/api/docs/assets/swagger-ui-bundle.js", "/api/docs/assets/swagger-ui.css"):
        assert asset in sources
        response = studio_api.get(asset)
        assert response.status_code == 200 and len(response.content) > 10_000


def test_the_spec_is_at_api_openapi_json_and_openapi_json_leads_there(studio_api):
    spec = studio_api.get("/api/openapi.json").json()
    assert "/api/state" in spec["paths"]
    alias = studio_api.get("/openapi.json", follow_redirects=False)
    assert alias.status_code in (302, 307) and alias.headers["location"] == "/api/openapi.json"
    assert studio_api.get("/openapi.json", follow_redirects=True).json() == spec
