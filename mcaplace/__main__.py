from mcaplace.cli import entry

entry()
