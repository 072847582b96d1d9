"""What a person looks at: the figures, the replay, the rendered diagrams and the gallery.

Imports from the floors below (run, systems, model, config); matplotlib loads only here.
"""
