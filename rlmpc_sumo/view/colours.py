"""The figures' one colour table for the background cars' intentions: `plot intentions`, the
replay's GIF frames and space_time.png all take their colours from here."""

INTENTION_COLOURS = {
    "take_way": "tab:red",
    "give_way": "tab:green",
    "cautious": "tab:orange",
    "sumo": "tab:purple",  # a car SUMO drives (traffic.model = "sumo")
}
