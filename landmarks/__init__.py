"""The trunk detector of Ali (2010, MSc thesis), one private module per stage of chapter 2."""

__all__: list[str] = []
