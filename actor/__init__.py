"""The actor service: plays the browser's own Chrome Dino game and publishes experience."""
import gymnasium

gymnasium.register(id="ChromeDino-v0", entry_point="actor.env:ChromeDinoEnv")
