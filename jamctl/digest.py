"""SHA-512 from CPython's builtin module, which NumPy has loaded already (``hashlib`` would load
OpenSSL: 3 ms of every run). Used for the disk cache's keys and digests and the result marker."""

try:
    from _sha512 import sha512
except ImportError:  # pragma: no cover - CPython >= 3.12 names it _sha2
    try:
        from _sha2 import sha512
    except ImportError:
        from hashlib import sha512

__all__ = ["sha512"]
