"""The gtp service: settings, store, use-cases, HTTP routes and the `gtp` command line."""

import gtp  # noqa: F401,E402  (first: it settles how numpy rounds before numpy is imported)
