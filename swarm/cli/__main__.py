from swarm.cli.app import app

app()
