"""The Dash app: one page a file under `pages/`, all data from the REST API.

`create_app(api_url, token)` builds it; the pages' callbacks reach the API
through `api()`, the client of the app serving the request.
"""

from __future__ import annotations

import json
from pathlib import Path

import dash
from dash import Dash, dcc, html
from exampc.dashboard.client import ApiClient

PAGES = Path(__file__).parent / "pages"
CLIENT_KEY = "EXAMPC_API_CLIENT"


def create_app(api_url: str, token: str | None = None) -> Dash:
    """The dashboard for the API at api_url (…/api/v1); token: bearer token for writes."""
    app = Dash(
        __name__,
        use_pages=True,
        pages_folder=str(PAGES),
        title="ExAMPC",
        suppress_callback_exceptions=True,
    )
    app.server.config[CLIENT_KEY] = ApiClient(api_url, token)
    # Plotly loaded while the first callback of a page with graphs is on the server
    # (assets/plotly_early.js); a page says it draws graphs when it registers
    paths = [p["relative_path"] for p in dash.page_registry.values() if p.get("graphs")]
    app.renderer = (
        "var renderer = new DashRenderer({request_pre: function (payload) "
        f"{{ window.exampcLoadPlotly(payload, {json.dumps(paths)}); }}}});"
    )
    app.layout = html.Div(
        [
            html.Header(
                [
                    html.Span("ExAMPC", className="brand"),
                    html.Nav(
                        [
                            dcc.Link(page["name"], href=page["relative_path"], className="nav")
                            for page in dash.page_registry.values()
                        ]
                    ),
                    html.Span(f"API {api_url}", className="api-url"),
                ],
                className="header",
            ),
            html.Main(dash.page_container, className="main"),
        ]
    )
    return app


def api() -> ApiClient:
    """The API client of the app serving the current callback."""
    return dash.get_app().server.config[CLIENT_KEY]
