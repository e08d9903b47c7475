"""polyprune's application side: everything that decides.

The garden model, perception, tracking and the application.
"""
