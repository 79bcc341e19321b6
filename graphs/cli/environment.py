"""The process environment a command runs in, checked before it starts (cli.main): a working
folder that still exists, and a standard output that can print every character.

- The working folder: a relative path is resolved against it (os.path.abspath), which
  fails with a bare "No such file or directory" once the folder has been deleted under the
  shell; pbcal says so instead, naming the folder as the shell knows it ($PWD, when that is gone too).
- Standard output: with an encoding that cannot show every character (PYTHONIOENCODING=ascii,
  a C locale), a path or name beyond it is printed escaped (backslashreplace, \\xe9 for é),
  as Python already does on standard error, rather than failing the command after its work.
"""

import os
import sys


def check_environment() -> None:
    """ValueError when the working folder no longer exists; standard output set to escape the
    characters its encoding cannot show (module docstring)."""
    try:
        os.getcwd()
    except FileNotFoundError:
        pwd = os.environ.get("PWD")                  # the shell's; it names the deleted folder if it is gone
        pwd = pwd if pwd and not os.path.exists(pwd) else None
        raise ValueError(f"the current folder {pwd + ' ' if pwd else ''}no longer exists (deleted while the shell "
                         f"was in it?); change to an existing folder") from None
    reconfigure = getattr(sys.stdout, "reconfigure", None)
    if reconfigure is not None:
        reconfigure(errors="backslashreplace")
