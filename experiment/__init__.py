"""The Pygame behavioural experiment, replay and analysis front end of jaxcross.

Everything with a screen, a keyboard or a participant lives here; the pure-JAX core in
``jaxcross`` never imports this package.
"""
