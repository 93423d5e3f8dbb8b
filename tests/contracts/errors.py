"""The exception classes take no data."""

from pcvnotes import errors

CONTRACTS = {}
EXEMPT = {name: "an exception class, raised by the package rather than called with data"
          for name in errors.__all__}
