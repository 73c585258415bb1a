"""Built-in scene specifications (TOML) and their loader."""

__all__: list[str] = []
