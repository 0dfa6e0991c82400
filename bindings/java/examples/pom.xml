<?xml version="1.0" encoding="UTF-8"?>
<!-- The example nodes: the oscillator (examples/oscillators as a Java node, the jar's main
     class), a listener, an async ground, and for bench/delegates.py the null node and JeroMQ's
     raw round trip. One jar, target/blacklion-examples.jar, and in target/lib the jars they run
     on (its manifest's class path); the Makefile copies them to build/java beside the launchers
     blacklion-java-oscillator, -listener, -ground, -null-node and -raw-rtt (launcher.sh). -->
<project xmlns="http://maven.apache.org/POM/4.0.0"
         xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance"
         xsi:schemaLocation="http://maven.apache.org/POM/4.0.0 https://maven.apache.org/xsd/maven-4.0.0.xsd">
  <modelVersion>4.0.0</modelVersion>
  <parent>
    <groupId>dev.blacklion</groupId>
    <artifactId>blacklion-parent</artifactId>
    <version>0.1.0</version>
  </parent>
  <artifactId>blacklion-examples</artifactId>
  <packaging>jar</packaging>
  <name>Black Lion example nodes (Java)</name>

  <dependencies>
    <dependency>
      <groupId>dev.blacklion</groupId>
      <artifactId>blacklion</artifactId>
      <version>${project.version}</version>
    </dependency>
    <dependency>
      <groupId>org.junit.jupiter</groupId>
      <artifactId>junit-jupiter</artifactId>
      <scope>test</scope>
    </dependency>
  </dependencies>

  <build>
    <finalName>blacklion-examples</finalName>
    <plugins>
      <plugin>
        <groupId>org.apache.maven.plugins</groupId>
        <artifactId>maven-dependency-plugin</artifactId>
        <executions>
          <execution>
            <id>runtime-jars</id>
            <phase>package</phase>
            <goals><goal>copy-dependencies</goal></goals>
            <configuration>
              <includeScope>runtime</includeScope>
              <outputDirectory>${project.build.directory}/lib</outputDirectory>
            </configuration>
          </execution>
        </executions>
      </plugin>
      <plugin>
        <groupId>org.apache.maven.plugins</groupId>
        <artifactId>maven-jar-plugin</artifactId>
        <configuration>
          <archive>
            <manifest>
              <mainClass>dev.blacklion.examples.oscillator.Mass</mainClass>
              <addClasspath>true</addClasspath>
              <classpathPrefix>lib/</classpathPrefix>
            </manifest>
          </archive>
        </configuration>
      </plugin>
    </plugins>
  </build>
</project>
