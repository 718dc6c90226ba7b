"""A pure-pursuit controller for ``tracking``, installed as a plugin (docs/extending.md)."""
