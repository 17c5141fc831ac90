from quadlog.cli.main import run

run()
