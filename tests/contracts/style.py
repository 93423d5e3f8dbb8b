"""Contracts of pcvnotes.style."""

from contracts import Contract

CONTRACTS = {"use": Contract(lambda: {"pdf": False})}
EXEMPT = {"STYLE": "a constant (path of the style file)",
          "PALETTE": "a constant (the colour cycle)"}
