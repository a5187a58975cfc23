"""The HTTP face: the app, routes, request checks, response schemas and problem rendering."""
