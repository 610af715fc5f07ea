"""The declarations of the FMUs (one module per FMU, read by both kinds and by the
native code generator; no pythonfmu).  This file imports nothing."""
