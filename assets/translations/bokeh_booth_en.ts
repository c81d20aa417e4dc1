<?xml version="1.0" encoding="utf-8"?>
<!DOCTYPE TS>
<TS version="2.1" language="en" sourcelanguage="en">
<context>
    <name>kiosk</name>
    <message numerus="yes">
        <source>%n picture(s). Tap one to see it large.</source>
        <translation>
            <numerusform>%n picture. Tap it to see it large.</numerusform>
            <numerusform>%n pictures. Tap one to see it large.</numerusform>
        </translation>
    </message>
    <message numerus="yes">
        <source>Wrong PIN. %n more tries before a lockout.</source>
        <translation>
            <numerusform>Wrong PIN. %n more try before a lockout.</numerusform>
            <numerusform>Wrong PIN. %n more tries before a lockout.</numerusform>
        </translation>
    </message>
    <message numerus="yes">
        <source>%n picture(s) copied, {refused} could not be copied. You can remove the stick.</source>
        <translation>
            <numerusform>%n picture copied, {refused} could not be copied. You can remove the stick.</numerusform>
            <numerusform>%n pictures copied, {refused} could not be copied. You can remove the stick.</numerusform>
        </translation>
    </message>
    <message numerus="yes">
        <source>%n picture(s) copied. You can remove the stick.</source>
        <translation>
            <numerusform>%n picture copied. You can remove the stick.</numerusform>
            <numerusform>%n pictures copied. You can remove the stick.</numerusform>
        </translation>
    </message>
    <message numerus="yes">
        <source>%n picture(s) copied. Please wait before removing the stick: ask a member of staff.</source>
        <translation>
            <numerusform>%n picture copied. Please wait before removing the stick: ask a member of staff.</numerusform>
            <numerusform>%n pictures copied. Please wait before removing the stick: ask a member of staff.</numerusform>
        </translation>
    </message>
</context>
</TS>
