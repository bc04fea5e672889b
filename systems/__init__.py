"""Blocks of the controller: plain numpy math plus thin Drake ``LeafSystem`` wrappers.

One module per block (see ``docs/architecture.md``).
"""
