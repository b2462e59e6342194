"""Hint texts shared by the error classes (standard library only)."""

__all__ = ['SINGULAR_HINT']

SINGULAR_HINT = 'larger own control costs R^ii often make the gain equations solvable'
