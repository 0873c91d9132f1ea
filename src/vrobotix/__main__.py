from vrobotix.cli import app

app()
