"""The FFI error cases of ``sempose._geom``, one module per binding area; tests/test_ffi_errors.py
runs every module of this package (its docstring gives the format)."""
