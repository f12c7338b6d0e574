"""python -m mcaplace.options [FILE.md]: print the option tables, or write them into FILE.md."""

import sys

from mcaplace.options.tables import option_tables, write_tables

if __name__ == "__main__":
    if len(sys.argv) > 1:
        write_tables(sys.argv[1])
    else:
        sys.stdout.write(option_tables())
