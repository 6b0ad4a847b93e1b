"""The contract between the dino services: key expressions, messages and transport.

Every service imports from here and from nowhere else outside its own package.
"""
