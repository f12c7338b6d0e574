from mcaplace._entry import run

run()
