"""Functions that wire the blocks of :mod:`systems` into Drake diagrams."""
