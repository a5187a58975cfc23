import gtp  # noqa: F401  (first, as every gtp entry point: it settles how numpy rounds)
