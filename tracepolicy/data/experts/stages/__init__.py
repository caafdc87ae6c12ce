"""The stage kinds of `ScriptedExpert`, one mixin each."""
