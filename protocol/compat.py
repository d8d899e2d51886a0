"""The two Python 3.11 standard-library pieces the project uses, with their maintained
backports on Python 3.10 (Ubuntu 22.04's Python, where the vendor's driver also runs).

`tomllib` began as `tomli`, and `asyncio.timeout` as `async_timeout.timeout`: same API, so a
caller imports the name from here and is the same code on every version.
"""

import sys

if sys.version_info >= (3, 11):
    from asyncio import timeout

    import tomllib
else:
    import tomli as tomllib
    from async_timeout import timeout

__all__ = ["timeout", "tomllib"]
