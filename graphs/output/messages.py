"""Error messages on one line: how the command line (graphs.cli.main) and the service
(graphs.service, HTTP 422 of a job ``pbcal run`` would refuse) show an error, the same words
in both."""

import re

LONGEST_WORD = 240       # characters of a word (a run without blanks) of a message shown whole


def one_line(exc: BaseException) -> str:
    """The message of an error on one line (a key or file name from the input may hold line
    breaks), a word longer than LONGEST_WORD (a 300 KB point id) cut to its first and last
    100 characters, saying how many were cut."""
    text = "".join(c if c.isprintable() else repr(c)[1:-1] for c in str(exc))
    return re.sub(rf"\S{{{LONGEST_WORD + 1},}}",
                  lambda m: f"{m[0][:100]}...[{len(m[0]) - 200} characters cut]...{m[0][-100:]}", text)
