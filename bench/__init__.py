"""The benchmarks: scripts that print figures measured side by side in one run.

Each script is a module of this package, run from the repository's root as
``python -m bench.<name>`` (``-m`` puts the current directory on ``sys.path``, so ``bench`` and
its common module import with no path set-up); ``bench.common`` holds what they share. The
package is not part of the installed ``fleet`` distribution; the tests import it from the root
(``pythonpath = ["."]`` in pytest's configuration).
"""
