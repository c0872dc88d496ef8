"""What the server keeps and bounds: sessions, slots for runs, limits on clients and the queue, Gradio's
cache, and the memory the last episodes hold."""
