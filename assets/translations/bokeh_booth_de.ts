<?xml version="1.0" encoding="utf-8"?>
<!DOCTYPE TS>
<TS version="2.1" language="de" sourcelanguage="en">
<context>
    <name>kiosk</name>
    <message>
        <source>Gallery</source>
        <translation>Galerie</translation>
    </message>
    <message>
        <source>Back to all pictures</source>
        <translation>Zurück zu allen Bildern</translation>
    </message>
    <message>
        <source>Copy this one to USB</source>
        <translation>Dieses auf USB kopieren</translation>
    </message>
    <message>
        <source>Done</source>
        <translation>Fertig</translation>
    </message>
    <message>
        <source>Select</source>
        <translation>Auswählen</translation>
    </message>
    <message>
        <source>Copy selected to USB</source>
        <translation>Auswahl auf USB kopieren</translation>
    </message>
    <message>
        <source>Copy all to USB</source>
        <translation>Alle auf USB kopieren</translation>
    </message>
    <message numerus="yes">
        <source>%n picture(s). Tap one to see it large.</source>
        <translation>
            <numerusform>%n Bild. Tippen Sie es an, um es groß zu sehen.</numerusform>
            <numerusform>%n Bilder. Tippen Sie eines an, um es groß zu sehen.</numerusform>
        </translation>
    </message>
    <message>
        <source>No pictures yet.</source>
        <translation>Noch keine Bilder.</translation>
    </message>
    <message>
        <source>Stop selecting</source>
        <translation>Auswahl beenden</translation>
    </message>
    <message>
        <source>Tap pictures to select them.</source>
        <translation>Tippen Sie Bilder an, um sie auszuwählen.</translation>
    </message>
    <message>
        <source>Copying to the USB stick… Please don&apos;t remove it.</source>
        <translation>Kopiere auf den USB-Stick … Bitte nicht abziehen.</translation>
    </message>
    <message>
        <source>Staff only</source>
        <translation>Nur für Personal</translation>
    </message>
    <message>
        <source>Enter the operator PIN.</source>
        <translation>Geben Sie die Betreiber-PIN ein.</translation>
    </message>
    <message>
        <source>Cancel</source>
        <translation>Abbrechen</translation>
    </message>
    <message>
        <source>Enter</source>
        <translation>Eingabe</translation>
    </message>
    <message>
        <source>Locked after wrong PINs: try again in {seconds} s.</source>
        <translation>Nach falschen PINs gesperrt: erneut versuchen in {seconds} s.</translation>
    </message>
    <message>
        <source>No operator PIN is set on this station.</source>
        <translation>An dieser Station ist keine Betreiber-PIN festgelegt.</translation>
    </message>
    <message>
        <source>Wrong PIN. Locked: try again in {seconds} s.</source>
        <translation>Falsche PIN. Gesperrt: erneut versuchen in {seconds} s.</translation>
    </message>
    <message>
        <source>Wrong PIN. Locked: try again in {minutes} min.</source>
        <translation>Falsche PIN. Gesperrt: erneut versuchen in {minutes} min.</translation>
    </message>
    <message numerus="yes">
        <source>Wrong PIN. %n more tries before a lockout.</source>
        <translation>
            <numerusform>Falsche PIN. Noch %n Versuch bis zur Sperre.</numerusform>
            <numerusform>Falsche PIN. Noch %n Versuche bis zur Sperre.</numerusform>
        </translation>
    </message>
    <message>
        <source>Focus: far away</source>
        <translation>Fokus: weit weg</translation>
    </message>
    <message>
        <source>Focus: {metres} m</source>
        <translation>Fokus: {metres} m</translation>
    </message>
    <message>
        <source>almost done</source>
        <translation>gleich fertig</translation>
    </message>
    <message>
        <source>about {seconds} s left</source>
        <translation>noch etwa {seconds} s</translation>
    </message>
    <message>
        <source>about {minutes} min left</source>
        <translation>noch etwa {minutes} min</translation>
    </message>
    <message numerus="yes">
        <source>%n picture(s) copied, {refused} could not be copied. You can remove the stick.</source>
        <translation>
            <numerusform>%n Bild kopiert, {refused} konnten nicht kopiert werden. Sie können den Stick abziehen.</numerusform>
            <numerusform>%n Bilder kopiert, {refused} konnten nicht kopiert werden. Sie können den Stick abziehen.</numerusform>
        </translation>
    </message>
    <message numerus="yes">
        <source>%n picture(s) copied. You can remove the stick.</source>
        <translation>
            <numerusform>%n Bild kopiert. Sie können den Stick abziehen.</numerusform>
            <numerusform>%n Bilder kopiert. Sie können den Stick abziehen.</numerusform>
        </translation>
    </message>
    <message numerus="yes">
        <source>%n picture(s) copied. Please wait before removing the stick: ask a member of staff.</source>
        <translation>
            <numerusform>%n Bild kopiert. Bitte ziehen Sie den Stick noch nicht ab: Fragen Sie das Personal.</numerusform>
            <numerusform>%n Bilder kopiert. Bitte ziehen Sie den Stick noch nicht ab: Fragen Sie das Personal.</numerusform>
        </translation>
    </message>
    <message>
        <source>Photographs of 3D worlds through a real lens</source>
        <translation>Fotografien von 3D-Welten durch ein echtes Objektiv</translation>
    </message>
    <message>
        <source>Touch to start</source>
        <translation>Zum Starten berühren</translation>
    </message>
    <message>
        <source>Staff</source>
        <translation>Personal</translation>
    </message>
    <message>
        <source>See the gallery</source>
        <translation>Zur Galerie</translation>
    </message>
    <message>
        <source>A picture made here</source>
        <translation>Ein hier entstandenes Bild</translation>
    </message>
    <message>
        <source>Choose a scene</source>
        <translation>Wählen Sie eine Szene</translation>
    </message>
    <message>
        <source>Which world would you like to photograph?</source>
        <translation>Welche Welt möchten Sie fotografieren?</translation>
    </message>
    <message>
        <source>Back</source>
        <translation>Zurück</translation>
    </message>
    <message>
        <source>Choose a look</source>
        <translation>Wählen Sie einen Look</translation>
    </message>
    <message>
        <source>Each look is a different lens. Pick the feeling you like.</source>
        <translation>Jeder Look ist ein anderes Objektiv. Wählen Sie die Stimmung, die Ihnen gefällt.</translation>
    </message>
    <message>
        <source>{focal} mm lens · f/{f_number} · {sensor} mm sensor</source>
        <translation>{focal}-mm-Objektiv · f/{f_number} · {sensor}-mm-Sensor</translation>
    </message>
    <message>
        <source>Show the lens numbers</source>
        <translation>Objektivdaten zeigen</translation>
    </message>
    <message>
        <source>Hide the lens numbers</source>
        <translation>Objektivdaten ausblenden</translation>
    </message>
    <message>
        <source>Tap what should be sharp</source>
        <translation>Tippen Sie an, was scharf sein soll</translation>
    </message>
    <message>
        <source>Preparing the preview…</source>
        <translation>Die Vorschau wird vorbereitet …</translation>
    </message>
    <message>
        <source>Take the picture</source>
        <translation>Bild aufnehmen</translation>
    </message>
    <message>
        <source>Making the blur preview…</source>
        <translation>Die Unschärfe-Vorschau wird berechnet …</translation>
    </message>
    <message>
        <source>Preview (approximate). The real lens makes the final picture.</source>
        <translation>Vorschau (ungefähr). Das echte Objektiv macht das fertige Bild.</translation>
    </message>
    <message>
        <source>No blur preview for this focus; the picture will show it.</source>
        <translation>Für diesen Fokus gibt es keine Unschärfe-Vorschau; das Bild wird sie zeigen.</translation>
    </message>
    <message>
        <source>Please wait…</source>
        <translation>Bitte warten …</translation>
    </message>
    <message>
        <source>The previous picture is still being finished.</source>
        <translation>Das vorige Bild wird noch fertiggestellt.</translation>
    </message>
    <message>
        <source>Taking your picture…</source>
        <translation>Ihr Bild wird aufgenommen …</translation>
    </message>
    <message>
        <source>The station shows your scene layer by layer to a real camera, and adds each photo to your picture.</source>
        <translation>Die Station zeigt Ihre Szene Schicht für Schicht einer echten Kamera und fügt jedes Foto Ihrem Bild hinzu.</translation>
    </message>
    <message>
        <source>The first layer is on its way…</source>
        <translation>Die erste Schicht ist unterwegs …</translation>
    </message>
    <message>
        <source>Getting ready</source>
        <translation>Vorbereitung</translation>
    </message>
    <message>
        <source>Stopping…</source>
        <translation>Wird gestoppt …</translation>
    </message>
    <message>
        <source>Layer {number} of {count}</source>
        <translation>Schicht {number} von {count}</translation>
    </message>
    <message>
        <source>Planning the layers</source>
        <translation>Die Schichten werden geplant</translation>
    </message>
    <message>
        <source>Finishing your picture</source>
        <translation>Ihr Bild wird fertiggestellt</translation>
    </message>
    <message>
        <source>Your picture</source>
        <translation>Ihr Bild</translation>
    </message>
    <message>
        <source>Saved in the gallery.</source>
        <translation>In der Galerie gespeichert.</translation>
    </message>
    <message>
        <source>Copy to USB stick</source>
        <translation>Auf USB-Stick kopieren</translation>
    </message>
    <message>
        <source>New picture</source>
        <translation>Neues Bild</translation>
    </message>
    <message>
        <source>Sorry!</source>
        <translation>Entschuldigung!</translation>
    </message>
    <message>
        <source>The staff can see what happened on their screen.</source>
        <translation>Das Personal sieht auf seinem Bildschirm, was passiert ist.</translation>
    </message>
    <message>
        <source>OK</source>
        <translation>OK</translation>
    </message>
</context>
<context>
    <name>language</name>
    <message>
        <source>English</source>
        <translation>Deutsch</translation>
    </message>
</context>
<context>
    <name>looks</name>
    <message>
        <source>Portrait</source>
        <translation>Porträt</translation>
    </message>
    <message>
        <source>A long lens wide open: the subject crisp, the background melts away.</source>
        <translation>Ein langes Objektiv mit offener Blende: das Motiv gestochen scharf, der Hintergrund zerfließt.</translation>
    </message>
    <message>
        <source>Classic 50 mm</source>
        <translation>Klassisch 50 mm</translation>
    </message>
    <message>
        <source>The photographer&apos;s everyday lens at f/1.8: natural view, soft background.</source>
        <translation>Das Alltagsobjektiv der Fotografen bei f/1,8: natürlicher Blick, weicher Hintergrund.</translation>
    </message>
    <message>
        <source>Classic 50 mm, stopped down</source>
        <translation>Klassisch 50 mm, abgeblendet</translation>
    </message>
    <message>
        <source>The same lens at f/2.8: more of the scene stays sharp.</source>
        <translation>Dasselbe Objektiv bei f/2,8: mehr von der Szene bleibt scharf.</translation>
    </message>
    <message>
        <source>Wide and bright</source>
        <translation>Weit und lichtstark</translation>
    </message>
    <message>
        <source>A 35 mm lens at f/1.4: more of the room, and still dreamy blur.</source>
        <translation>Ein 35-mm-Objektiv bei f/1,4: mehr vom Raum und trotzdem traumhafte Unschärfe.</translation>
    </message>
    <message>
        <source>Everything sharp</source>
        <translation>Alles scharf</translation>
    </message>
    <message>
        <source>A small aperture: near and far both in focus, like a phone camera.</source>
        <translation>Eine kleine Blende: nah und fern zugleich scharf, wie bei einer Handykamera.</translation>
    </message>
</context>
<context>
    <name>messages</name>
    <message>
        <source>Something went wrong. Please ask a member of staff.</source>
        <translation>Etwas ist schiefgegangen. Bitte wenden Sie sich an das Personal.</translation>
    </message>
    <message>
        <source>That setting can&apos;t be used. Please choose another.</source>
        <translation>Diese Einstellung ist nicht möglich. Bitte wählen Sie eine andere.</translation>
    </message>
    <message>
        <source>The booth is busy with another picture. Please wait a moment.</source>
        <translation>Die Station macht gerade ein anderes Bild. Bitte warten Sie einen Moment.</translation>
    </message>
    <message>
        <source>This look can&apos;t be made on this station. Please choose another look.</source>
        <translation>Dieser Look ist an dieser Station nicht möglich. Bitte wählen Sie einen anderen.</translation>
    </message>
    <message>
        <source>This scene can&apos;t be shown right now. Please choose another.</source>
        <translation>Diese Szene kann gerade nicht gezeigt werden. Bitte wählen Sie eine andere.</translation>
    </message>
    <message>
        <source>The camera station needs a moment. Please try again.</source>
        <translation>Die Kamerastation braucht einen Moment. Bitte versuchen Sie es noch einmal.</translation>
    </message>
    <message>
        <source>Cancelled.</source>
        <translation>Abgebrochen.</translation>
    </message>
    <message>
        <source>The station needs to be calibrated. Please ask a member of staff.</source>
        <translation>Die Station muss kalibriert werden. Bitte wenden Sie sich an das Personal.</translation>
    </message>
    <message>
        <source>The picture couldn&apos;t be saved. Please ask a member of staff.</source>
        <translation>Das Bild konnte nicht gespeichert werden. Bitte wenden Sie sich an das Personal.</translation>
    </message>
    <message>
        <source>The USB stick was removed too early. Your pictures are safe: please insert it and try again.</source>
        <translation>Der USB-Stick wurde zu früh abgezogen. Ihre Bilder sind sicher: Bitte stecken Sie ihn wieder ein und versuchen Sie es noch einmal.</translation>
    </message>
    <message>
        <source>The USB stick is full. Please use another stick.</source>
        <translation>Der USB-Stick ist voll. Bitte verwenden Sie einen anderen Stick.</translation>
    </message>
    <message>
        <source>USB export is not available on this station right now.</source>
        <translation>Das Kopieren auf USB ist an dieser Station gerade nicht möglich.</translation>
    </message>
    <message>
        <source>The USB stick could not be used. Please ask a member of staff.</source>
        <translation>Der USB-Stick kann nicht verwendet werden. Bitte wenden Sie sich an das Personal.</translation>
    </message>
    <message>
        <source>This station can&apos;t make that picture with this look. Tap something farther away, or choose another look.</source>
        <translation>Dieses Bild ist mit diesem Look an dieser Station nicht möglich. Tippen Sie auf etwas weiter Entferntes oder wählen Sie einen anderen Look.</translation>
    </message>
</context>
<context>
    <name>scenes</name>
    <message>
        <source>Room with spheres</source>
        <translation>Raum mit Kugeln</translation>
    </message>
    <message>
        <source>Holiday lights</source>
        <translation>Festbeleuchtung</translation>
    </message>
    <message>
        <source>Fence and crate</source>
        <translation>Zaun und Kiste</translation>
    </message>
    <message>
        <source>Still life with fairy lights</source>
        <translation>Stillleben mit Lichterkette</translation>
    </message>
    <message>
        <source>A street at night</source>
        <translation>Eine Straße bei Nacht</translation>
    </message>
    <message>
        <source>Bust before foliage</source>
        <translation>Büste vor Laub</translation>
    </message>
</context>
</TS>
