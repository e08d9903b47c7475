"""Errors that reach a user as one clear line."""


class UserError(Exception):
    """Bad input from a user (file, argument, command): the message names what is wrong."""
