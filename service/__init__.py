"""The gtp service: settings, store, use-cases, HTTP routes and the `gtp` command line."""
