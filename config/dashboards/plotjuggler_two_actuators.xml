<?xml version='1.0' encoding='UTF-8'?>
<root>
 <tabbed_widget parent="main_window" name="Main Window">
  <Tab tab_name="biceps" containers="1">
   <Container>
    <DockSplitter orientation="-" count="3" sizes="0.333333;0.333333;0.333333">
     <DockArea name="tension (N)">
      <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
       <range left="0" right="10" bottom="0" top="1"/>
       <limitY/>
       <curve name="/biceps/state/tension" color="#1f77b4"/>
       <curve name="/biceps/state/tension_setpoint" color="#d62728"/>
       <curve name="/biceps/tension_command/data" color="#7f7f7f"/>
      </plot>
     </DockArea>
     <DockArea name="duty (fraction)">
      <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
       <range left="0" right="10" bottom="0" top="1"/>
       <limitY/>
       <curve name="/biceps/state/duty" color="#1f77b4"/>
      </plot>
     </DockArea>
     <DockArea name="tendon length (m)">
      <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
       <range left="0" right="10" bottom="0" top="1"/>
       <limitY/>
       <curve name="/biceps/state/tendon_length" color="#1f77b4"/>
      </plot>
     </DockArea>
    </DockSplitter>
   </Container>
  </Tab>
  <Tab tab_name="triceps" containers="1">
   <Container>
    <DockSplitter orientation="-" count="3" sizes="0.333333;0.333333;0.333333">
     <DockArea name="tension (N)">
      <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
       <range left="0" right="10" bottom="0" top="1"/>
       <limitY/>
       <curve name="/triceps/state/tension" color="#1f77b4"/>
       <curve name="/triceps/state/tension_setpoint" color="#d62728"/>
       <curve name="/triceps/tension_command/data" color="#7f7f7f"/>
      </plot>
     </DockArea>
     <DockArea name="duty (fraction)">
      <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
       <range left="0" right="10" bottom="0" top="1"/>
       <limitY/>
       <curve name="/triceps/state/duty" color="#1f77b4"/>
      </plot>
     </DockArea>
     <DockArea name="tendon length (m)">
      <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
       <range left="0" right="10" bottom="0" top="1"/>
       <limitY/>
       <curve name="/triceps/state/tendon_length" color="#1f77b4"/>
      </plot>
     </DockArea>
    </DockSplitter>
   </Container>
  </Tab>
  <currentTabIndex index="0"/>
 </tabbed_widget>
 <use_relative_time_offset enabled="1"/>
 <Plugins>
  <plugin ID="ROS2 Topic Subscriber">
   <use_header_stamp value="false"/>
   <selected_topics value="/biceps/state;/biceps/tension_command;/triceps/state;/triceps/tension_command"/>
  </plugin>
 </Plugins>
 <previouslyLoaded_Streamer name="ROS2 Topic Subscriber"/>
 <customMathEquations/>
 <snippets/>
</root>
