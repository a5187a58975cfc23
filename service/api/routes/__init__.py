"""HTTP routes by resource: each module holds one APIRouter; routes parse and render, use-cases work."""
