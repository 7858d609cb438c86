"""Dashboard (Dash): an API client."""
